"""Batched lift simulation: a pool of mujoco_warp worlds fed by a queue of grasps.

Arrays are allocated once per pool: mujoco_warp's Data, the per-world state of ``state.FIELDS``
(one (rows, nworld) array per kind, :func:`world_arrays`, the kernels' ``lift_kernels.World``),
the queue and the per-grasp results; the kernels get them as the structs of ``lift_kernels``,
each launch listing its inputs and outputs.
The step loop (the hooks' drive, ``mjw.step``, the verdict and penetration kernels of
``lift_kernels``, collecting the grasps that are over and starting the next ones) is captured
in a graph of ``chunk`` steps and replayed with one host read of the queue's progress per graph;
the host copies results once per pool. Imports warp and mujoco_warp (with ``lift_kernels``):
the other physics modules import this one only where a Warp backend runs.
"""

from __future__ import annotations

import logging
import time

import mujoco_warp as mjw
import numpy as np
import warp as wp

from wiregrasp_batch.physics import drive_warp, state
from wiregrasp_batch.physics import lift_kernels as kernels
from wiregrasp_batch.physics.backends import start_warp
from wiregrasp_batch.physics.codes import UNDECIDED, Finish, Verdict
from wiregrasp_batch.physics.types import BatchResult, Lift, LiveState, live_state, result_arrays
from wiregrasp_batch.physics.variations import grasp_fields, put_variation, rest_loads, tip_z
from wiregrasp_batch.planning.hooks import mocap_pose

log = logging.getLogger(__name__)

# Steps per captured graph. On CUDA, long graphs amortise launch gaps. On Warp's CPU device a
# captured launch costs more to record than to replay and its recording is never freed (measured:
# ~1.5 MB per world per part with 100-step graphs, flat with 2-step graphs, which also ran 3x
# faster end to end): keep CPU graphs short.
_GRAPH_CHUNK = {"cuda": 100, "cpu": 2}


def resolve_device(backend: str) -> str:
    """Warp device for a backend: 'cuda' / 'cpu'; 'auto' picks CUDA when present. Where no
    CUDA driver exists, Warp's start-up warning that it found none is not printed: a run on
    the CPU needs none."""
    start_warp()
    if backend == "cpu":
        return "cpu"
    if backend in ("cuda", "auto"):
        if wp.is_cuda_available():
            return "cuda:0"
        if backend == "cuda":
            raise RuntimeError("--backend cuda: no CUDA device is available")
        return "cpu"
    raise ValueError(backend)


def overflow_mask() -> int:
    """Overflow bits that make a world untrustworthy: dropped contacts or constraint rows.

    Solver and line-search iteration limits are not included: they leave a valid (if less
    converged) state, and are reported through the penetration and instability checks.
    """
    t = mjw.OverflowType
    bits = t.NEFC | t.NJMAX_NNZ | t.BROADPHASE | t.NARROWPHASE | t.CCD | t.NVMAX | t.EPA_HORIZON
    return int(bits)


# mujoco_warp block sizes of the solve's tiled kernels (m.block_dim). They default to 128 / 64
# threads a world, sized for far larger systems than one free body and a few rows: 32 measured
# 1.02-1.03x faster on an H100 at 16384 worlds, verdicts within the GPU's run-to-run agreement
# (docs/performance.md).
SOLVE_BLOCK_DIMS = {"update_gradient_JTDAJ_dense": 32, "update_gradient_cholesky": 32}


# Warp dtype of each kind of the per-world state (state.KINDS).
_DTYPES = {"int": wp.int32, "float": wp.float32, "vec2": wp.vec2, "vec3": wp.vec3,
           "vec4": wp.vec4}


def _device_array(host, kind: str):
    """A host array of one kind ((rows, ...) values) on the current Warp device."""
    return wp.array(np.asarray(host, np.int32 if kind == "int" else np.float32),
                    dtype=_DTYPES[kind])


def world_arrays(nworld: int) -> dict:
    """Kind -> (rows, nworld) device array of the per-world state (a ``lift_kernels.World``
    of them is the kernels' ``world_in`` / ``world_out``), every world at its reset values."""
    return {kind: _device_array(np.repeat(rows[:, None], nworld, axis=1), kind)
            for kind, rows in state.start_values().items()}


def device_model(mjm, deterministic: bool = False):
    """The scene's mujoco_warp Model on the current Warp device, tuned for the lift.

    Overflow warnings are off (the bits are set in ``d.overflow`` anyway and read by the
    verdicts; the per-world device printf would only flood the log and slow every step), the
    scene's contact sensors are off (they serve MuJoCo C; here the contacts are read directly),
    and the solve's block sizes are :data:`SOLVE_BLOCK_DIMS`. ``deterministic`` turns on
    mujoco_warp's deterministic mode (sorted contacts, canonical constraint rows, ordered
    atomics).
    """
    m = mjw.put_model(mjm)
    m.opt.warn_overflow = 0
    m.opt.disableflags = int(m.opt.disableflags) | int(mjw.DisableBit.SENSOR)
    if deterministic:
        m.opt.deterministic = int(mjw.DeterminismType.ALL)
    for name, dim in SOLVE_BLOCK_DIMS.items():
        if hasattr(m.block_dim, name):
            setattr(m.block_dim, name, dim)
    return m


def pool_stop(progress, ngrasp: int, handover_live: int) -> str | None:
    """What a pool does after a graph of steps, from its queue's progress read on the host.

    Returns 'done' (every grasp collected), 'handover' (the queue is empty and at most
    ``handover_live`` grasps are still running: another backend finishes them) or None (keep
    stepping).

    Parameters
    ----------
    progress : (2,) int
        Grasps handed out (may count past ``ngrasp``) and grasps collected (kernel
        ``collect``).
    """
    handed, collected = min(int(progress[0]), ngrasp), int(progress[1])
    if collected >= ngrasp:
        return "done"
    if handed >= ngrasp and 0 < handed - collected <= handover_live:
        return "handover"
    return None


class WarpBatch:
    """A pool of worlds on a Warp device fed by a queue of grasps; allocates in ``__init__``,
    launches in ``run``.

    Each world runs one grasp at a time. When a grasp is over (failed, proven steady, or at the
    end of its lift), kernel ``collect`` writes its final verdict and metrics to the grasp's
    slot and hands the world the next grasp of the queue (an atomic counter), and kernel
    ``reset`` starts it from the start state: all on the device, inside the captured graph of
    steps; the host reads the queue's progress once per graph. A world's grasp depends on
    nothing but the grasp and the start state, so verdicts do not depend on the pool's size or
    on which world runs which grasp. With as many worlds as grasps this is one batch.

    Parameters
    ----------
    lift : types.Lift
        The scene, the hooks' motion and the rules.
    hook_xy : (ngrasp, 4, 2) float
        Hook positions per grasp, m.
    hook_yaw : (ngrasp, 4) float
        Hook yaws per grasp, rad.
    device : str
        'cpu' or 'cuda:N'.
    buffers : (int, int)
        Contact and constraint buffers per world (nconmax, njmax).
    retire : bool
        A decided grasp is over (its world takes the next grasp, or is parked: kernel
        ``park_failed``) rather than simulated to the end of its lift; verdicts are the same
        either way.
    deterministic : bool
        mujoco_warp's deterministic mode: a rerun on a GPU repeats every bit. Off by default:
        on a GPU the default contact order comes from atomics and varies run to run.
    start : LiveState, optional
        One world's state every grasp starts from (``settle_warp``: the settled part, its step
        count, time and verdict references); default the model's initial state at step 0.
    nworld : int, optional
        Worlds of the pool (default: one per grasp).
    variation : variations.WorldVariation, optional
        Each grasp's friction, density, centre of mass and tip start heights (trials). The
        model fields are per world: a world starting a grasp takes the grasp's (kernel
        ``reset_rows``), so a pool of any size streams them.

    Attributes
    ----------
    live : LiveState or None
        After ``run`` with a hand-over: the running grasps' state (``worlds``: their grasp
        indices), for another backend.
    steps_done : int
        Steps ``run`` simulated.
    timings : dict
        Seconds per phase: allocate, first_step, capture, step, read.
    """

    def __init__(self, lift: Lift, hook_xy, hook_yaw, device: str, buffers,
                 retire: bool = True, deterministic: bool = False,
                 start: LiveState | None = None, nworld: int | None = None, variation=None):
        t0 = time.perf_counter()
        mjm, info = lift.mjm, lift.info
        self.lift, self.device, self.info, self.retire = lift, device, info, retire
        self.ngrasp = ng = len(hook_xy)
        self.nworld = nw = max(1, min(nworld or ng, ng))
        self.dt = lift.timestep_s
        self.live = None
        self.steps_done = 0
        self._overflow = np.zeros(0, np.int64)  # the results' overflow bits (``_read``)
        self._graphs = {}  # (steps, nstep) -> graph of ``advance`` on Warp's CPU device
        with wp.ScopedDevice(device):
            self.m = device_model(mjm, deterministic)
            # per-grasp Model fields (trials): name -> (each grasp's row, each world's)
            self.varied = ({} if variation is None else
                           put_variation(self.m, grasp_fields(self.m, mjm, info, variation), nw))
            self.d = mjw.make_data(mjm, nworld=nw, nconmax=buffers[0], njmax=buffers[1])
            pos, quat = mocap_pose(hook_xy, hook_yaw, tip_z(info, variation))
            self.queue = kernels.Queue()
            self.queue.pos = wp.array(pos.astype(np.float32), dtype=wp.vec3)
            self.queue.quat = wp.array(quat.astype(np.float32), dtype=wp.quat)
            self.queue.rest_load = wp.array(
                rest_loads(info, variation, ng).astype(np.float32), dtype=float)
            # per world: the grasp it runs (-1: idle), whether to start it; the queue's
            # progress [handed out, collected]; the verdict counts
            self.pool = kernels.Pool()
            self.pool.slot = wp.array(np.arange(nw, dtype=np.int32))
            self.pool.reset = wp.full(nw, 1, dtype=int)
            self.pool.progress = wp.array(np.array([nw, 0], np.int32))
            self.pool.counts = wp.zeros(len(Verdict), dtype=int)
            self.pool.ngrasp = ng
            # per world its state (an array per kind, world_<kind>: the kernels' World); per
            # grasp the results (its world's state at the end, finalised)
            self.world_arrays = world_arrays(nw)
            self.world = kernels.world(self.world_arrays)
            self.res = {kind: _device_array(np.zeros((len(rows), ng) + rows.shape[1:]), kind)
                        for kind, rows in state.start_values().items()}
            self.res_untrusted = wp.zeros(ng, dtype=int)
            self.results = kernels.world(self.res)
            # per world, each step: the bed's and the hooks' vertical loads (part_loads)
            self.data = kernels.data_of(self.d, wp.zeros(nw, dtype=float),
                                        wp.zeros(nw, dtype=float))
            self.part = kernels.part_of(info, self.m)
            self.hooks = drive_warp.hooks_of(info)
            self.motion = drive_warp.lift_motion(lift.motion)
            self.rules = kernels.verdict_rules(lift.rules, overflow_mask())
            self.start = start_struct(mjm, start)
            self._reset()  # every world starts its grasp
        self.timings = {"allocate": time.perf_counter() - t0}

    def _run(self, nstep: int, flush: bool = False):
        """The kernels' :class:`lift_kernels.Run` of a lift of ``nstep`` steps."""
        r = kernels.Run()
        r.nstep, r.retire, r.flush = nstep, int(self.retire), int(flush)
        r.end_s = float(nstep * self.dt)
        r.min_rise_m = self.lift.motion.min_rise_m(r.end_s)
        return r

    def advance(self, n: int, nstep: int) -> None:
        """``n`` steps of a lift of ``nstep`` steps (the settle of ``settle_warp``): on a GPU
        launched one by one (capturing a graph would cost more than the steps), on Warp's CPU
        device as a replayed graph of two steps (eager launches cost it far more)."""
        with wp.ScopedDevice(self.device):
            self._steps(min(n, 1), nstep)  # loads (compiles) every module
            done = min(n, 1)
            if self.device == "cpu" and n - done >= 2:
                graph = self._graphs.get((2, nstep))
                if graph is None:  # recorded once (not run), replayed by every later call
                    graph = self._graphs[(2, nstep)] = self._capture(2, nstep)
                while n - done >= 2:
                    wp.capture_launch(graph)
                    done += 2
            self._steps(n - done, nstep)
            wp.synchronize()

    def _steps(self, n: int, nstep: int) -> None:
        """``n`` steps of a lift of ``nstep`` steps: the hooks' drive, parking, mjw.step, the
        penetration, loads and verdict kernels, then the pool's collect and reset."""
        run, nw, naconmax = self._run(nstep), self.nworld, self.d.naconmax
        part, data, world = self.part, self.data, self.world
        for _ in range(n):
            wp.launch(drive_warp.hook_drive, dim=(nw, 4),
                      inputs=[self.hooks, self.motion, self.d.time],
                      outputs=[self.d.qpos, self.d.qvel, self.d.qfrc_applied])
            if self.retire:
                wp.launch(kernels.park_failed, dim=nw, inputs=[part, world], outputs=[data])
            mjw.step(self.m, self.d)
            wp.launch(kernels.max_penetration, dim=naconmax, inputs=[part, data, world],
                      outputs=[world])
            wp.launch(kernels.part_loads, dim=naconmax, inputs=[part, data, world],
                      outputs=[data])
            wp.launch(kernels.judge_step, dim=nw,
                      inputs=[part, self.motion, self.rules, run, data, world],
                      outputs=[data, world])
            self._collect(run)
            self._reset()

    def _collect(self, run) -> None:
        """Kernel ``collect``: the grasps that are over to their results, the next ones
        handed out."""
        wp.launch(kernels.collect, dim=self.nworld, inputs=[run, self.rules, self.pool, self.world],
                  outputs=[self.pool, self.results, self.res_untrusted])

    def _reset(self) -> None:
        """Start the grasps of the worlds marked to start one: their per-grasp Model fields
        (trials), then kernel ``reset``."""
        pool = self.pool
        for rows, field in self.varied.values():
            wp.launch(kernels.RESET_ROWS[field.dtype], dim=(self.nworld, field.shape[1]),
                      inputs=[pool.slot, pool.reset, rows], outputs=[field])
        wp.launch(kernels.reset, dim=self.nworld,
                  inputs=[self.part, self.start, self.queue, pool],
                  outputs=[pool, self.data, self.world])

    def run(self, nstep: int, use_graph: bool = True, handover_live: int = 0,
            on_steps=None) -> BatchResult:
        """Run every grasp's lift of ``nstep`` steps through the pool; one host read of the
        queue's progress per graph of steps (:func:`pool_stop`), one copy of the results.

        ``handover_live`` > 0: once the queue is empty and at most that many grasps are still
        running, stop; ``self.live`` then holds their state (:class:`LiveState`) for another
        backend to finish, and the result is final only for the other grasps.
        ``on_steps(steps done, grasps collected)``, if given, is called after the first step
        (which loads the kernels) and after each graph, from the progress read anyway.
        """
        with wp.ScopedDevice(self.device):
            t0 = time.perf_counter()
            self._steps(1, nstep)  # first step outside capture: loads (compiles) every module
            wp.synchronize()
            self.timings["first_step"] = time.perf_counter() - t0
            if on_steps is not None:
                on_steps(1, 0)
            chunk = min(_GRAPH_CHUNK["cpu" if self.device == "cpu" else "cuda"],
                        max(nstep - 1, 1))
            graph = self._capture(chunk, nstep) if use_graph and nstep - 1 >= chunk else None
            t0 = time.perf_counter()
            done, what = self._replay(graph, chunk, nstep, handover_live, on_steps)
            if what == "handover":
                ints = self.world_arrays["int"].numpy()
                live = np.flatnonzero(undecided_worlds(self.pool.slot.numpy(),
                                                       ints[state.Row.code],
                                                       ints[state.Row.finish]))
                self.live = self._export(live)
                self._collect(self._run(nstep, flush=True))  # decided grasps still stepping
            wp.synchronize()
            self.timings["step"] = time.perf_counter() - t0
            self.steps_done = done
            t0 = time.perf_counter()
            out = self._read()
            self.timings["read"] = time.perf_counter() - t0
        out.timings_s = dict(self.timings)
        return out

    def _capture(self, chunk: int, nstep: int):
        """A CUDA (or CPU) graph of ``chunk`` steps."""
        t0 = time.perf_counter()
        with wp.ScopedCapture() as cap:
            self._steps(chunk, nstep)
        self.timings["capture"] = time.perf_counter() - t0
        return cap.graph

    def _replay(self, graph, chunk: int, nstep: int, handover_live: int, on_steps=None):
        """Replay ``graph`` (or ``chunk`` steps without one) until :func:`pool_stop` says
        stop. With one world per grasp every lift ends by step ``nstep``: the last steps up to
        it run one by one, so that exactly ``nstep`` are simulated. Returns (steps done, what
        stopped it)."""
        horizon = nstep if self.nworld == self.ngrasp else None
        rounds = -(-self.ngrasp // self.nworld)  # each world's lifts end within nstep steps
        limit = (rounds + 1) * nstep
        done, what = 1, None
        while what is None:
            if horizon is not None and horizon - done < chunk:
                self._steps(horizon - done, nstep)
                done = horizon
            else:
                if graph is not None:
                    wp.capture_launch(graph)
                else:
                    self._steps(chunk, nstep)
                done += chunk
            progress = self.pool.progress.numpy()
            if on_steps is not None:
                on_steps(min(done, nstep), int(progress[1]))
            what = pool_stop(progress, self.ngrasp, handover_live)
            if what is None and done >= limit:
                raise RuntimeError(f"the world pool did not finish its {self.ngrasp} grasps in "
                                   f"{done} steps")
        return done, what

    def world_state(self, worlds) -> dict:
        """Name -> (k, ...) host array (int64 / float64): the state of pool ``worlds``
        (indices); its overflow bits only those of :func:`overflow_mask`."""
        values = state.unpack({kind: a.numpy()[:, worlds]
                               for kind, a in self.world_arrays.items()})
        values["overflow"] &= overflow_mask()
        return values

    def _export(self, worlds) -> LiveState:
        """The state of pool ``worlds`` (indices), as float64 host arrays; ``worlds`` of the
        LiveState are the grasps they run."""
        d = self.d

        def g(a):
            return a.numpy()[worlds].astype(np.float64)

        return live_state(self.pool.slot.numpy()[worlds].astype(np.int64), g(d.time), g(d.qpos),
                          g(d.qvel), g(d.qacc_warmstart),
                          d.cvel.numpy()[worlds].astype(np.float64), self.world_state(worlds))

    def _read(self) -> BatchResult:
        """The per-grasp results, one copy to the host (their overflow bits kept for
        :meth:`overflowed_grasps`)."""
        values = state.unpack({kind: self.res[kind].numpy() for kind in state.KINDS})
        self._overflow = values["overflow"] & overflow_mask()
        nacon, naconmax = int(self.d.nacon.numpy()[0]), int(self.d.naconmax)
        notes = []
        if nacon > naconmax:  # every world running then got the overflow bit: untrusted
            notes.append(f"contact pool overflow: {nacon} contacts for {naconmax} slots")
        counts = self.pool.counts.numpy()
        return BatchResult(
            **result_arrays(values, self.res_untrusted.numpy()),
            counts={v.label: int(n) for v, n in zip(Verdict, counts, strict=True)},
            notes=notes)

    def overflowed_grasps(self):
        """(k,) int: the collected grasps whose contacts or constraint rows overflowed before
        their decision (after ``run``: from the results it read)."""
        return np.flatnonzero(self._overflow)

    def overflowed(self) -> bool:
        """Whether any grasp, collected or handed over, dropped contacts or constraints before
        its decision."""
        return bool(len(self.overflowed_grasps())
                    or (self.live is not None and self.live.untrusted.any()))


def start_struct(mjm, start=None):
    """The kernels' :class:`lift_kernels.Start` every grasp starts from: ``start`` (a one-world
    ``LiveState``), or the model's initial state at step 0."""
    if start is None:
        qpos, qvel, warm, t0 = mjm.qpos0, np.zeros(mjm.nv), np.zeros(mjm.nv), 0.0
        cvel = np.zeros((mjm.nbody, 6))
    else:
        qpos, qvel = start.qpos[0], start.qvel[0]
        warm, t0 = start.qacc_warmstart[0], float(start.time[0])
        cvel = start.cvel[0]
    s = kernels.Start()
    s.time = t0
    s.qpos, s.qvel = _device_array(qpos, "float"), _device_array(qvel, "float")
    s.qacc_warmstart = _device_array(warm, "float")
    s.cvel = wp.array(np.asarray(cvel, np.float32), dtype=wp.spatial_vector)
    s.state = kernels.world({kind: _device_array(rows[:, None], kind)  # one world
                             for kind, rows in state.start_values(start).items()})
    return s


def undecided_worlds(slot, code, finish):
    """(nworld,) bool: pool worlds running a grasp that is neither failed, nor proven a
    success, nor at its lift's end."""
    return (np.asarray(slot) >= 0) & (np.asarray(code) == UNDECIDED) & (
        np.asarray(finish) == Finish.RUNNING)


def settle_warp(lift: Lift, hook_xy, hook_yaw, device: str, nconmax: int, njmax: int,
                nsettle: int, nstep: int, deterministic: bool = False):
    """Settle one world (hooks ``hook_xy`` (4, 2), ``hook_yaw`` (4,)) on the device for
    ``nsettle`` steps of a lift of ``nstep``.

    Returns (LiveState of the one world at step ``nsettle``, its verdict code: ``UNDECIDED``,
    or ``UNSTABLE`` if it blew up while settling, with its failure time)."""
    b = WarpBatch(lift, np.asarray(hook_xy)[None], np.asarray(hook_yaw)[None], device,
                  (nconmax, njmax), deterministic=deterministic)
    b.advance(nsettle, nstep)
    live = b._export(np.zeros(1, np.int64))
    return live, int(b.world_state([0])["code"][0]), float(live.t_fail[0])
