"""Batched lift simulation: a pool of mujoco_warp worlds fed by a queue of grasps.

The only module (with ``kernels/``) that imports warp. Arrays are allocated once per pool, the
step loop (hook motion, ``mjw.step``, the verdict and penetration kernels, collecting the grasps
that are over and starting the next ones) is captured in a graph of ``chunk`` steps and replayed
with one host read of the queue's progress per graph; the host copies results once per pool.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from wiregrasp_batch.physics.types import BatchResult, LiveState
from wiregrasp_batch.physics.verdicts import VerdictParams

log = logging.getLogger(__name__)

# Steps per captured graph. On CUDA, long graphs amortise launch gaps. On Warp's CPU device a
# captured launch costs more to record than to replay and its recording is never freed (measured:
# ~1.5 MB per world per part with 100-step graphs, flat with 2-step graphs, which also ran 3x
# faster end to end): keep CPU graphs short.
_GRAPH_CHUNK = {"cuda": 100, "cpu": 2}


def resolve_device(backend: str) -> str:
    """Warp device for a backend: 'cuda' / 'cpu'; 'auto' picks CUDA when present."""
    import warp as wp

    wp.config.log_level = logging.WARNING  # no "module ... load took" line per kernel
    wp.init()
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
    import mujoco_warp as mjw

    t = mjw.OverflowType
    bits = t.NEFC | t.NJMAX_NNZ | t.BROADPHASE | t.NARROWPHASE | t.CCD | t.NVMAX | t.EPA_HORIZON
    return int(bits)


# mujoco_warp block sizes of the solve's tiled kernels (m.block_dim). They default to 128 / 64
# threads a world, sized for far larger systems than one free body and a few rows: 32 measured
# 1.02-1.03x faster on an H100 at 16384 worlds, verdicts within the GPU's run-to-run agreement
# (docs/performance.md).
SOLVE_BLOCK_DIMS = {"update_gradient_JTDAJ_dense": 32, "update_gradient_cholesky": 32}


def verdict_inputs(vp: VerdictParams, nstep: int) -> list:
    """The Params arguments of kernel ``verdict_step`` (after the Model ones), in order, for a
    lift of ``nstep`` steps."""
    import warp as wp

    tol = wp.vec4(vp.steady_drift_m, vp.steady_rot_rad, vp.steady_speed_m_s,
                  vp.steady_spin_rad_s)
    return [vp.settle_s, vp.lift_speed_m_s, vp.lift_height_m, vp.slack_m, vp.fall_m,
            vp.tilt_rad, vp.max_speed_m_s, vp.t_end_s, vp.steady_steps,
            max(vp.steady_window_s, 1e-9), tol, vp.timestep_s, vp.stop_step, vp.jump_step,
            nstep]


def device_model(mjm, deterministic: bool = False):
    """The scene's mujoco_warp Model on the current Warp device, tuned for the lift.

    Overflow warnings are off (the bits are set in ``d.overflow`` anyway and read by the
    verdicts; the per-world device printf would only flood the log and slow every step), the
    scene's contact sensors are off (they serve MuJoCo C; here the contacts are read directly),
    and the solve's block sizes are :data:`SOLVE_BLOCK_DIMS`. ``deterministic`` turns on
    mujoco_warp's deterministic mode (sorted contacts, canonical constraint rows, ordered
    atomics).
    """
    import mujoco_warp as mjw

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
        model fields are per world, so a pool with a variation has one world per grasp.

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
        import mujoco_warp as mjw
        import warp as wp

        from wiregrasp_batch.physics.variations import put_variation, tip_z
        from wiregrasp_batch.physics.verdicts import Verdict
        from wiregrasp_batch.planning.hooks import mocap_pose

        t0 = time.perf_counter()
        self.device = device
        self.info, self.vp, self.retire = info, vp, retire
        self.ngrasp = ng = len(hook_xy)
        self.nworld = nw = max(1, min(nworld or ng, ng))
        if variation is not None and nw != ng:
            raise ValueError("per-grasp physics variations need one world per grasp")
        self.dt = float(mjm.opt.timestep)
        self.nq, self.nv = int(mjm.nq), int(mjm.nv)
        self.live = None
        self.steps_done = 0
        with wp.ScopedDevice(device):
            self.m = device_model(mjm, deterministic)
            if variation is not None:
                put_variation(self.m, mjm, info, variation)
            self.d = mjw.make_data(mjm, nworld=nw, nconmax=nconmax, njmax=njmax)
            pos, quat = mocap_pose(hook_xy, hook_yaw, tip_z(info, variation))
            self.queue_pos = wp.array(pos.astype(np.float32), dtype=wp.vec3)
            self.queue_quat = wp.array(quat.astype(np.float32), dtype=wp.quat)
            z = lambda n=nw, dtype=float: wp.zeros(n, dtype=dtype)  # noqa: E731
            # per world: the grasp it runs (-1: idle), whether to start it, its hooks' start
            self.slot, self.reset_flag = wp.array(np.arange(nw, dtype=np.int32)), z(dtype=int)
            self.reset_flag.fill_(1)
            self.wire_z0 = z()
            # per world: the verdict state (VerdictTracker's)
            self.code, self.t_fail = z(dtype=int), z()
            self.max_tilt, self.max_slip, self.ref_rel, self.ref_z, self.rise = (
                z(), z(), z(), z(), z())
            self.ref_quat = wp.zeros(nw, dtype=wp.vec4)
            self.max_lean_yaw = wp.zeros(nw, dtype=wp.vec2)
            self.pen_bed, self.pen_wire = z(), z()
            self.overflow = z(dtype=int)  # d.overflow bits up to each world's decision
            # finish state (kernels.lift RUNNING, STEADY: an early success, ENDED) and the
            # decision time, and the early success rule's window
            self.finish, self.t_decided = z(dtype=int), z()
            self.win_n = wp.full(nw, -1, dtype=int)
            self.win_pos = wp.zeros(nw, dtype=wp.vec3)
            self.win_quat = wp.zeros(nw, dtype=wp.vec4)
            self.win_max = wp.zeros(nw, dtype=wp.vec4)
            self.step = z(dtype=int)  # steps of its lift each world has done
            # per grasp: the results; the queue's progress [handed out, collected]; counts
            self.res = {name: z(ng, wp.vec2 if dtype == "vec2" else dtype)
                        for name, dtype in RESULT_ARRAYS}
            self.progress = wp.array(np.array([nw, 0], np.int32))
            self.counts = wp.zeros(len(Verdict), dtype=int)
            self.start = self._start_state(mjm, start)
            self._launch_reset()
        self.timings = {"allocate": time.perf_counter() - t0}

    def _start_state(self, mjm, start):
        """The device arrays and values every grasp starts from (kernel ``reset``)."""
        import warp as wp

        if start is None:
            qpos, qvel, warm = mjm.qpos0, np.zeros(mjm.nv), np.zeros(mjm.nv)
            values = dict(time=0.0, step=0, ref_rel=0.0, ref_z=0.0, ref_quat=(1, 0, 0, 0),
                          pen_bed=0.0, pen_wire=0.0, overflow=0)
        else:
            qpos, qvel, warm = start.qpos[0], start.qvel[0], start.qacc_warmstart[0]
            values = dict(time=float(start.time[0]), step=int(start.step[0]),
                          ref_rel=float(start.ref_rel[0]), ref_z=float(start.ref_z[0]),
                          ref_quat=tuple(float(x) for x in start.ref_quat[0]),
                          pen_bed=float(start.pen_bed[0]), pen_wire=float(start.pen_wire[0]),
                          overflow=overflow_mask() if start.untrusted[0] else 0)
        arrays = [wp.array(np.asarray(x, np.float32), dtype=float) for x in (qpos, qvel, warm)]
        return values, arrays

    def _launch_reset(self) -> None:
        """Kernel ``reset`` over the pool: starts the grasps ``collect`` handed out."""
        import warp as wp

        from wiregrasp_batch.kernels import lift

        (v, (qpos, qvel, warm)), d = self.start, self.d
        wp.launch(lift.reset, dim=self.nworld,
                  inputs=[self.nq, self.nv, v["time"], v["step"], v["ref_rel"], v["ref_z"],
                          wp.vec4(*v["ref_quat"]), v["pen_bed"], v["pen_wire"], v["overflow"],
                          qpos, qvel, warm, self.queue_pos, self.queue_quat, self.slot],
                  outputs=[self.reset_flag, self.code, self.finish, self.step, self.t_fail,
                           self.t_decided, self.max_tilt, self.max_slip, self.max_lean_yaw,
                           self.ref_rel,
                           self.ref_z, self.ref_quat, self.rise, self.pen_bed, self.pen_wire,
                           self.overflow, self.win_n, self.win_pos, self.win_quat,
                           self.win_max, self.wire_z0, d.qpos,
                           d.qvel, d.qacc_warmstart, d.time, d.mocap_pos, d.mocap_quat,
                           d.overflow])

    def _launch_collect(self, nstep: int, flush: bool = False) -> None:
        """Kernel ``collect`` over the pool, for a lift of ``nstep`` steps."""
        import warp as wp

        from wiregrasp_batch.kernels import lift
        from wiregrasp_batch.physics.verdicts import min_rise_m

        t_end = float(nstep * self.dt)
        r = self.res
        wp.launch(lift.collect, dim=self.nworld,
                  inputs=[self.ngrasp, nstep, int(self.retire), int(flush), t_end,
                          min_rise_m(t_end, self.vp), 2.0 * self.info.wire_radius_m,
                          overflow_mask(), self.code, self.finish, self.step, self.t_fail,
                          self.t_decided, self.max_tilt, self.max_slip, self.max_lean_yaw,
                          self.rise, self.pen_bed,
                          self.pen_wire, self.overflow],
                  outputs=[self.slot, self.reset_flag] + [r[name] for name, _ in RESULT_ARRAYS]
                  + [self.counts, self.progress])

    def advance(self, n: int, nstep: int) -> None:
        """``n`` steps of a lift of ``nstep`` steps (the settle of ``settle_warp``): on a GPU
        launched one by one (capturing a graph would cost more than the steps), on Warp's CPU
        device as a replayed graph of two steps (eager launches cost it far more)."""
        import warp as wp

        with wp.ScopedDevice(self.device):
            self._steps(min(n, 1), nstep)  # loads (compiles) every module
            done = min(n, 1)
            if self.device == "cpu" and n - done >= 2:
                graph = self._capture(2, nstep)  # recorded, not run
                while n - done >= 2:
                    wp.capture_launch(graph)
                    done += 2
            self._steps(n - done, nstep)
            wp.synchronize()

    def _steps(self, n: int, nstep: int) -> None:
        """``n`` steps of a lift of ``nstep`` steps: the hooks' drive, parking, mjw.step, the
        penetration and verdict kernels, then the pool's collect and reset."""
        import mujoco_warp as mjw
        import warp as wp

        from wiregrasp_batch.kernels import lift

        m, d, vp, info = self.m, self.d, self.vp, self.info
        for _ in range(n):
            wp.launch(lift.hook_drive, dim=(self.nworld, 4),
                      inputs=[info.hook_qposadr, info.hook_dofadr, vp.settle_s,
                              vp.lift_speed_m_s, vp.lift_height_m, self.dt, d.time],
                      outputs=[d.qpos, d.qvel])
            if self.retire:
                wp.launch(lift.park_failed, dim=self.nworld,
                          inputs=[info.part_qposadr, info.part_dofadr, self.code, self.finish],
                          outputs=[d.qpos, d.qvel])
            mjw.step(m, d)
            wp.launch(lift.max_penetration, dim=d.naconmax,
                      inputs=[info.bed_geom, d.nacon, d.contact.dist, d.contact.geom,
                              d.contact.worldid, self.code, self.finish],
                      outputs=[self.pen_bed, self.pen_wire])
            wp.launch(lift.verdict_step, dim=self.nworld,
                      inputs=[info.part_qposadr, info.part_dofadr,
                              *verdict_inputs(vp, nstep), d.time, d.qpos, d.qvel, self.wire_z0,
                              d.overflow],
                      outputs=[self.code, self.t_fail, self.max_tilt, self.max_slip,
                               self.max_lean_yaw, self.ref_rel, self.ref_z, self.ref_quat,
                               self.rise, self.overflow, self.finish, self.t_decided, self.win_n,
                               self.win_pos, self.win_quat, self.win_max, self.step])
            self._launch_collect(nstep)
            self._launch_reset()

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
        import warp as wp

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
                live = np.flatnonzero(undecided_worlds(self.slot.numpy(), self.code.numpy(),
                                                       self.finish.numpy()))
                self.live = self._export(live)
                self._launch_collect(nstep, flush=True)  # decided grasps still stepping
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
        import warp as wp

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
        import warp as wp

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

    def _export(self, worlds) -> LiveState:
        """The state of pool ``worlds`` (indices), as float64 host arrays; ``worlds`` of the
        LiveState are the grasps they run."""
        d = self.d

        def g(a):
            return a.numpy()[worlds].astype(np.float64)

        return LiveState(
            worlds=self.slot.numpy()[worlds].astype(np.int64),
            step=self.step.numpy()[worlds].astype(np.int64), time=g(d.time), qpos=g(d.qpos),
            qvel=g(d.qvel), qacc_warmstart=g(d.qacc_warmstart), t_fail=g(self.t_fail),
            max_tilt=g(self.max_tilt), max_slip=g(self.max_slip),
            max_lean_yaw=g(self.max_lean_yaw), ref_rel=g(self.ref_rel),
            ref_z=g(self.ref_z), ref_quat=g(self.ref_quat), rise=g(self.rise),
            pen_bed=g(self.pen_bed), pen_wire=g(self.pen_wire),
            untrusted=(self.overflow.numpy()[worlds] & overflow_mask()) != 0,
            win_n=self.win_n.numpy()[worlds].astype(np.int64), win_pos=g(self.win_pos),
            win_quat=g(self.win_quat), win_max=g(self.win_max))

    def _read(self) -> BatchResult:
        from wiregrasp_batch.physics.verdicts import Verdict

        r = {name: a.numpy() for name, a in self.res.items()}
        nacon, naconmax = int(self.d.nacon.numpy()[0]), int(self.d.naconmax)
        notes = []
        if nacon > naconmax:  # every world running then got the overflow bit: untrusted
            notes.append(f"contact pool overflow: {nacon} contacts for {naconmax} slots")
        f64 = lambda name: r[name].astype(np.float64)  # noqa: E731
        return BatchResult(
            code=r["code"].astype(np.int32), t_fail_s=f64("t_fail"),
            t_decided_s=f64("t_decided"), max_tilt_rad=f64("max_tilt"),
            max_slip_m=f64("max_slip"), max_lean_rad=f64("max_lean_yaw")[:, 0],
            max_yaw_rad=f64("max_lean_yaw")[:, 1], rise_m=f64("rise"), pen_wire_m=f64("pen_wire"),
            pen_bed_m=f64("pen_bed"), untrusted=r["untrusted"].astype(bool),
            counts={v.label: int(n) for v, n in zip(Verdict, self.counts.numpy(), strict=True)},
            notes=notes)

    def overflowed_grasps(self):
        """(k,) int: the collected grasps whose contacts or constraint rows overflowed before
        their decision (one host read)."""
        return np.flatnonzero(self.res["overflow"].numpy() & overflow_mask())

    def overflowed(self) -> bool:
        """Whether any grasp, collected or handed over, dropped contacts or constraints before
        its decision."""
        return bool(len(self.overflowed_grasps())
                    or (self.live is not None and self.live.untrusted.any()))


# The per-grasp result arrays of a pool (kernel ``collect``), name and dtype.
RESULT_ARRAYS = (("code", int), ("t_fail", float), ("t_decided", float), ("max_tilt", float),
                 ("max_slip", float), ("max_lean_yaw", "vec2"), ("rise", float),
                 ("pen_bed", float), ("pen_wire", float), ("untrusted", int), ("overflow", int))


def undecided_worlds(slot, code, finish):
    """(nworld,) bool: pool worlds running a grasp that is neither failed, nor proven a
    success, nor at its lift's end."""
    from wiregrasp_batch.physics.verdicts import Verdict

    return (np.asarray(slot) >= 0) & (np.asarray(code) == Verdict.SUCCESS) & (
        np.asarray(finish) == 0)


def settle_warp(mjm, info, hook_xy, hook_yaw, vp: VerdictParams, device: str, nconmax: int,
                njmax: int, nsettle: int, nstep: int, deterministic: bool = False):
    """Settle one world (hooks ``hook_xy`` (4, 2), ``hook_yaw`` (4,)) on the device for
    ``nsettle`` steps of a lift of ``nstep``.

    Returns (LiveState of the one world at step ``nsettle``, its verdict code: ``NONE``, or
    ``UNSTABLE`` if it blew up while settling, with its failure time)."""
    b = WarpBatch(mjm, info, np.asarray(hook_xy)[None], np.asarray(hook_yaw)[None], vp, device,
                  nconmax, njmax, deterministic=deterministic)
    b.advance(nsettle, nstep)
    live = b._export(np.zeros(1, np.int64))
    live.untrusted[:] = bool(b.overflow.numpy()[0] & overflow_mask())
    return live, int(b.code.numpy()[0]), float(b.t_fail.numpy()[0])
