"""Batched lift simulation: a pool of mujoco_warp worlds fed by a queue of grasps.

Arrays are allocated once per pool: mujoco_warp's Data, the per-world state of ``state.FIELDS``
(one (rows, nworld) array per kind, :func:`world_arrays`, the kernels' ``lift_kernels.World``),
the queue and the per-grasp results.
The step loop (hook motion, ``mjw.step``, the verdict and penetration kernels of
``lift_kernels``, collecting the grasps that are over and starting the next ones) is captured
in a graph of ``chunk`` steps and replayed with one host read of the queue's progress per graph;
the host copies results once per pool. Imports warp and mujoco_warp (with ``lift_kernels``):
the other physics modules import this one only where a Warp backend runs.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import mujoco_warp as mjw
import numpy as np
import warp as wp

from wiregrasp_batch.physics import lift_kernels as lift
from wiregrasp_batch.physics import state
from wiregrasp_batch.physics.backends import start_warp
from wiregrasp_batch.physics.codes import UNDECIDED, Finish, Verdict
from wiregrasp_batch.physics.types import BatchResult, LiveState, live_state, result_arrays
from wiregrasp_batch.physics.variations import grasp_fields, put_variation, rest_loads, tip_z
from wiregrasp_batch.physics.verdicts import VerdictParams, min_rise_m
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


def rule_args(vp: VerdictParams, nstep: int) -> dict:
    """The Params of kernel ``judge_step`` by name, for a lift of ``nstep`` steps: the
    VerdictParams fields, the early success rule's tolerances as one vector and its window's
    length kept above zero."""
    args = {f.name: getattr(vp, f.name) for f in dataclasses.fields(vp)}
    args.update(steady_tol=wp.vec4(vp.steady_drift_m, vp.steady_rot_rad, vp.steady_speed_m_s,
                                   vp.steady_spin_rad_s),
                steady_window_s=max(vp.steady_window_s, 1e-9), nstep=nstep)
    return args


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
    mjm : mujoco.MjModel
    info : scene.SceneInfo
    hook_xy : (ngrasp, 4, 2) float
        Hook positions per grasp, m.
    hook_yaw : (ngrasp, 4) float
        Hook yaws per grasp, rad.
    vp : VerdictParams
    device : str
        'cpu' or 'cuda:N'.
    nconmax, njmax : int
        Contact and constraint buffers per world.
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

    def __init__(self, mjm, info, hook_xy, hook_yaw, vp: VerdictParams, device: str,
                 nconmax: int, njmax: int, retire: bool = True, deterministic: bool = False,
                 start: LiveState | None = None, nworld: int | None = None, variation=None):
        t0 = time.perf_counter()
        self.device = device
        self.info, self.vp, self.retire = info, vp, retire
        self.ngrasp = ng = len(hook_xy)
        self.nworld = nw = max(1, min(nworld or ng, ng))
        self.dt = float(mjm.opt.timestep)
        self.live = None
        self.steps_done = 0
        self._overflow = np.zeros(0, np.int64)  # the results' overflow bits (``_read``)
        self._graphs = {}  # (steps, nstep) -> graph of ``advance`` on Warp's CPU device
        with wp.ScopedDevice(device):
            self.m = device_model(mjm, deterministic)
            # per-grasp Model fields (trials): name -> (each grasp's row, each world's)
            self.varied = ({} if variation is None else
                           put_variation(self.m, grasp_fields(self.m, mjm, info, variation), nw))
            self.d = mjw.make_data(mjm, nworld=nw, nconmax=nconmax, njmax=njmax)
            pos, quat = mocap_pose(hook_xy, hook_yaw, tip_z(info, variation))
            self.queue_pos = wp.array(pos.astype(np.float32), dtype=wp.vec3)
            self.queue_quat = wp.array(quat.astype(np.float32), dtype=wp.quat)
            self.queue_rest_load = wp.array(rest_loads(info, variation, ng).astype(np.float32),
                                            dtype=float)
            # per world: the grasp it runs (-1: idle), whether to start it, its state (an
            # array per kind, world_<kind>: the kernels' World)
            self.slot = wp.array(np.arange(nw, dtype=np.int32))
            self.reset_flag = wp.full(nw, 1, dtype=int)
            world = world_arrays(nw)
            self.world_int, self.world_float = world["int"], world["float"]
            self.world_vec2, self.world_vec3, self.world_vec4 = (world["vec2"], world["vec3"],
                                                                 world["vec4"])
            # per grasp: the results (its world's state at the end, finalised); the queue's
            # progress [handed out, collected]; the verdict counts
            self.res = {kind: _device_array(np.zeros((len(rows), ng) + rows.shape[1:]), kind)
                        for kind, rows in state.start_values().items()}
            self.res["untrusted"] = wp.zeros(ng, dtype=int)
            self.progress = wp.array(np.array([nw, 0], np.int32))
            # per world, each step: the bed's and the hooks' vertical loads (part_loads)
            self.bed_load = wp.zeros(nw, dtype=float)
            self.hook_load = wp.zeros(nw, dtype=float)
            self.counts = wp.zeros(len(Verdict), dtype=int)
            self.args = self._names(mjm, start)
            self._reset()  # every world starts its grasp
        self.timings = {"allocate": time.perf_counter() - t0}

    def _names(self, mjm, start) -> dict:
        """Every kernel argument of the pool by name (``lift_kernels.launch``): the model's
        addresses, mujoco_warp's Data, the per-world state, the pool, the results and the start
        state every grasp starts from (kernel ``reset``: ``start``, or the model's initial
        state at step 0)."""
        info, d = self.info, self.d
        if start is None:
            qpos, qvel, warm, t0 = mjm.qpos0, np.zeros(mjm.nv), np.zeros(mjm.nv), 0.0
            cvel = np.zeros((mjm.nbody, 6))
        else:
            qpos, qvel = start.qpos[0], start.qvel[0]
            warm, t0 = start.qacc_warmstart[0], float(start.time[0])
            cvel = start.cvel[0]
        names = {
            "nq": int(mjm.nq), "nv": int(mjm.nv), "opt_timestep": self.dt,
            "part_qposadr": info.part_qposadr, "part_dofadr": info.part_dofadr,
            "hook_qposadr": info.hook_qposadr, "hook_dofadr": info.hook_dofadr,
            "hook_inertia_kg": info.hook_inertia_kg, "hook_weight_n": info.hook_weight_n,
            "qfrc_applied": d.qfrc_applied, "powder_eq": info.powder_eq,
            "eq_active": d.eq_active, "bed_load": self.bed_load, "hook_load": self.hook_load,
            "part_body": info.part_body, "geom_bodyid": self.m.geom_bodyid,
            "contact_frame": d.contact.frame, "contact_dim": d.contact.dim,
            "contact_efc_address": d.contact.efc_address, "efc_force": d.efc.force,
            "bed_geom": info.bed_geom, "time": d.time, "qpos": d.qpos, "qvel": d.qvel,
            "qacc_warmstart": d.qacc_warmstart, "mocap_pos": d.mocap_pos,
            "mocap_quat": d.mocap_quat, "overflow": d.overflow, "nacon": d.nacon,
            "contact_dist": d.contact.dist, "contact_geom": d.contact.geom,
            "contact_worldid": d.contact.worldid, "slot": self.slot, "reset": self.reset_flag,
            "queue_pos": self.queue_pos, "queue_quat": self.queue_quat,
            "queue_rest_load": self.queue_rest_load,
            "progress": self.progress, "counts": self.counts,
            "res_untrusted": self.res["untrusted"], "ngrasp": self.ngrasp,
            "retire": int(self.retire),
            "max_pen_m": 2.0 * info.wire_radius_m, "overflow_mask": overflow_mask(),
            "start_time": t0, "start_warmstart": _device_array(warm, "float"),
            "start_qpos": _device_array(qpos, "float"), "start_qvel": _device_array(qvel, "float"),
            "nbody": int(mjm.nbody), "cvel": d.cvel,
            "start_cvel": wp.array(np.asarray(cvel, np.float32), dtype=wp.spatial_vector),
        }
        names["start"] = lift.world({kind: _device_array(rows[:, None], kind)  # one world
                                     for kind, rows in state.start_values(start).items()})
        names["world"] = lift.world({kind: getattr(self, f"world_{kind}") for kind in state.KINDS})
        names["res"] = lift.world(self.res)
        return names

    def _collect_args(self, nstep: int, flush: bool = False) -> dict:
        """The Params of kernel ``collect`` for a lift of ``nstep`` steps."""
        end_s = float(nstep * self.dt)
        return {"nstep": nstep, "flush": int(flush), "end_s": end_s,
                "min_rise_m": min_rise_m(end_s, self.vp)}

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
        names = {**self.args, **rule_args(self.vp, nstep), **self._collect_args(nstep)}
        nw = self.nworld
        for _ in range(n):
            lift.launch(lift.hook_drive, (nw, 4), names)
            if self.retire:
                lift.launch(lift.park_failed, nw, names)
            mjw.step(self.m, self.d)
            lift.launch(lift.max_penetration, self.d.naconmax, names)
            lift.launch(lift.part_loads, self.d.naconmax, names)
            lift.launch(lift.judge_step, nw, names)
            lift.launch(lift.collect, nw, names)
            self._reset(names)

    def _reset(self, names=None) -> None:
        """Start the grasps of the worlds marked to start one: their per-grasp Model fields
        (trials), then kernel ``reset``."""
        names = names or self.args
        for rows, field in self.varied.values():
            wp.launch(lift.RESET_ROWS[field.dtype], dim=(self.nworld, field.shape[1]),
                      inputs=[self.slot, self.reset_flag, rows], outputs=[field])
        lift.launch(lift.reset, self.nworld, names)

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
                ints = self.world_int.numpy()
                live = np.flatnonzero(undecided_worlds(self.slot.numpy(),
                                                       ints[state.ROW["code"]],
                                                       ints[state.ROW["finish"]]))
                self.live = self._export(live)
                # decided grasps still stepping
                lift.launch(lift.collect, self.nworld,
                            {**self.args, **self._collect_args(nstep, flush=True)})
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
            progress = self.progress.numpy()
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
        values = state.unpack({kind: getattr(self, f"world_{kind}").numpy()[:, worlds]
                               for kind in state.KINDS})
        values["overflow"] &= overflow_mask()
        return values

    def _export(self, worlds) -> LiveState:
        """The state of pool ``worlds`` (indices), as float64 host arrays; ``worlds`` of the
        LiveState are the grasps they run."""
        d = self.d

        def g(a):
            return a.numpy()[worlds].astype(np.float64)

        return live_state(self.slot.numpy()[worlds].astype(np.int64), g(d.time), g(d.qpos),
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
        return BatchResult(
            **result_arrays(values, self.res["untrusted"].numpy()),
            counts={v.label: int(n) for v, n in zip(Verdict, self.counts.numpy(), strict=True)},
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


def undecided_worlds(slot, code, finish):
    """(nworld,) bool: pool worlds running a grasp that is neither failed, nor proven a
    success, nor at its lift's end."""
    return (np.asarray(slot) >= 0) & (np.asarray(code) == UNDECIDED) & (
        np.asarray(finish) == Finish.RUNNING)


def settle_warp(mjm, info, hook_xy, hook_yaw, vp: VerdictParams, device: str, nconmax: int,
                njmax: int, nsettle: int, nstep: int, deterministic: bool = False):
    """Settle one world (hooks ``hook_xy`` (4, 2), ``hook_yaw`` (4,)) on the device for
    ``nsettle`` steps of a lift of ``nstep``.

    Returns (LiveState of the one world at step ``nsettle``, its verdict code: ``UNDECIDED``,
    or ``UNSTABLE`` if it blew up while settling, with its failure time)."""
    b = WarpBatch(mjm, info, np.asarray(hook_xy)[None], np.asarray(hook_yaw)[None], vp, device,
                  nconmax, njmax, deterministic=deterministic)
    b.advance(nsettle, nstep)
    live = b._export(np.zeros(1, np.int64))
    return live, int(b.world_state([0])["code"][0]), float(live.t_fail[0])
