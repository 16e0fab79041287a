"""Batched lift simulation: one mujoco_warp world per combination, stepped together.

The only module (with ``kernels/``) that imports warp. Arrays are allocated once per batch, the
step loop (hook motion, ``mjw.step``, verdict and penetration kernels) is captured in a graph of
``chunk`` steps and replayed with no host sync; the host copies results once per batch.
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


def early_stop(code, retire: bool, handover_live: int, finish=None) -> str | None:
    """What a batch does after a graph of steps, from its verdict codes on the host.

    Returns 'done' (every verdict decided, and decided worlds are retired: nothing is left to
    step), 'handover' (at most ``handover_live`` worlds undecided: another backend finishes
    them) or None (keep stepping).

    Parameters
    ----------
    code : (nworld,) int
        Current verdict codes (``Verdict.SUCCESS``: no failure yet).
    finish : (nworld,) int, optional
        Nonzero where the early success rule decided a success or the world's lift ended
        (kernel ``verdict_step``).
    """
    live = int(np.count_nonzero(undecided(code, finish)))
    if live == 0 and retire:
        return "done"
    if 0 < live <= handover_live:
        return "handover"
    return None


def undecided(code, finish=None):
    """(nworld,) bool: worlds neither failed, nor proven a success, nor at their lift's end."""
    from wiregrasp_batch.physics.verdicts import Verdict

    out = np.asarray(code) == Verdict.SUCCESS
    return out if finish is None else out & (np.asarray(finish) == 0)


class WarpBatch:
    """One batch of worlds on a Warp device; allocates in ``__init__``, launches in ``run``.

    Parameters
    ----------
    mjm : mujoco.MjModel
    info : scene.SceneInfo
    hook_xy : (nworld, 4, 2) float
        Hook positions per world, m.
    hook_yaw : (nworld, 4) float
        Hook yaws per world, rad.
    vp : VerdictParams
    device : str
        'cpu' or 'cuda:N'.
    nconmax, njmax : int
        Contact and constraint buffers per world.
    retire : bool
        Park the part of every world whose verdict is decided (kernel ``park_failed``), so that
        failed worlds stop costing collision and solver work; verdicts are the same either way.
    deterministic : bool
        mujoco_warp's deterministic mode: a rerun on a GPU repeats every bit. Off by default:
        on a GPU the default contact order comes from atomics and varies run to run.

    Attributes
    ----------
    live : LiveState or None
        After ``run`` with a hand-over: the undecided worlds' state, for another backend.
    steps_done : int
        Steps ``run`` simulated (fewer than asked when it stopped early).
    timings : dict
        Seconds per phase: allocate, first_step, capture, step, read.
    """

    def __init__(self, mjm, info, hook_xy, hook_yaw, vp: VerdictParams, device: str,
                 nconmax: int, njmax: int, retire: bool = True, deterministic: bool = False,
                 start: LiveState | None = None):
        import mujoco_warp as mjw
        import warp as wp

        from wiregrasp_batch.physics.verdicts import Verdict
        from wiregrasp_batch.planning.hooks import mocap_pose

        t0 = time.perf_counter()
        self.device = device
        self.info, self.vp, self.retire = info, vp, retire
        self.nworld = nw = len(hook_xy)
        self.dt = float(mjm.opt.timestep)
        self.live = None
        self.steps_done = 0
        with wp.ScopedDevice(device):
            self.m = device_model(mjm, deterministic)
            self.d = mjw.make_data(mjm, nworld=nw, nconmax=nconmax, njmax=njmax)
            pos, quat = mocap_pose(hook_xy, hook_yaw, info.tip_z_m)
            pos, quat = pos.astype(np.float32), quat.astype(np.float32)
            self.d.mocap_pos.assign(pos)
            self.d.mocap_quat.assign(quat)
            self.hook_z0 = wp.array(pos[:, :, 2], dtype=float)
            self.wire_z0 = wp.array(pos[:, :, 2].mean(axis=1), dtype=float)
            z = lambda dtype=float: wp.zeros(nw, dtype=dtype)  # noqa: E731
            self.code, self.t_fail = z(int), z()
            self.max_tilt, self.max_slip, self.ref_rel, self.ref_z, self.rise = (
                z(), z(), z(), z(), z())
            self.ref_quat = wp.array(np.tile([1, 0, 0, 0], (nw, 1)).astype(np.float32),
                                     dtype=wp.vec4)
            self.pen_bed, self.pen_wire = z(), z()
            self.untrusted = z(int)
            self.overflow = z(int)  # d.overflow bits up to each world's decision
            # finish state (kernels.lift RUNNING, STEADY: an early success, ENDED) and the
            # decision time, and the early success rule's window (VerdictTracker)
            self.finish, self.t_decided = z(int), z()
            self.win_n = wp.full(nw, -1, dtype=int)
            self.win_pos = wp.zeros(nw, dtype=wp.vec3)
            self.win_quat = wp.array(np.tile([1, 0, 0, 0], (nw, 1)).astype(np.float32),
                                     dtype=wp.vec4)
            self.win_max = wp.zeros(nw, dtype=wp.vec4)
            self.step = z(int)  # steps of its lift each world has done
            self.counts = wp.zeros(len(Verdict), dtype=int)
            if start is not None:
                self._load(start)
        self.timings = {"allocate": time.perf_counter() - t0}

    def _load(self, start: LiveState) -> None:
        """Start every world from ``start`` (one row per world): its physical state, time, step
        count and verdict state (settling once, ``settle_warp``)."""
        import warp as wp

        d = self.d

        def put(a, x):
            a.assign(np.ascontiguousarray(x, dtype=np.float32))

        put(d.qpos, start.qpos)
        put(d.qvel, start.qvel)
        put(d.qacc_warmstart, start.qacc_warmstart)
        put(d.time, start.time)
        for name in ("t_fail", "max_tilt", "max_slip", "ref_rel", "ref_z", "rise", "pen_bed",
                     "pen_wire", "win_pos", "win_quat", "win_max", "ref_quat"):
            put(getattr(self, name), getattr(start, name))
        self.step.assign(np.asarray(start.step, np.int32))
        self.win_n.assign(np.asarray(start.win_n, np.int32))
        self.overflow.assign(np.where(start.untrusted, overflow_mask(), 0).astype(np.int32))
        wp.synchronize()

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
        """``n`` steps of a lift of ``nstep`` steps: hook motion, parking, mjw.step, the
        penetration and verdict kernels."""
        import mujoco_warp as mjw
        import warp as wp

        from wiregrasp_batch.kernels import lift

        m, d, vp, info = self.m, self.d, self.vp, self.info
        for _ in range(n):
            wp.launch(lift.hook_motion, dim=(self.nworld, 4),
                      inputs=[vp.settle_s, vp.lift_speed_m_s, vp.lift_height_m, d.time,
                              self.hook_z0], outputs=[d.mocap_pos])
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
                              *verdict_inputs(vp, nstep), d.time,
                              d.qpos, d.qvel, self.wire_z0, d.overflow],
                      outputs=[self.code, self.t_fail, self.max_tilt, self.max_slip,
                               self.ref_rel, self.ref_z, self.ref_quat, self.rise,
                               self.overflow, self.finish, self.t_decided, self.win_n,
                               self.win_pos, self.win_quat, self.win_max, self.step])

    def run(self, nstep: int, use_graph: bool = True, handover_live: int = 0) -> BatchResult:
        """Step ``nstep`` times and reduce. One host copy at the end.

        ``handover_live`` > 0: after each graph of steps, stop early once at most that many
        worlds are undecided (one host read of the verdict codes per graph); ``self.live``
        then holds their state (:class:`LiveState`) for another backend to finish, and the
        result is final only for the other worlds. With ``retire``, stepping also ends once
        every verdict is decided (frozen: nothing left to judge). ``self.steps_done`` says how
        many steps ran.
        """
        import warp as wp

        with wp.ScopedDevice(self.device):
            t0 = time.perf_counter()
            self._steps(1, nstep)  # first step outside capture: loads (compiles) every module
            wp.synchronize()
            self.timings["first_step"] = time.perf_counter() - t0
            chunk = min(_GRAPH_CHUNK["cpu" if self.device == "cpu" else "cuda"],
                        max(nstep - 1, 1))
            graph = self._capture(chunk, nstep) if use_graph and nstep - 1 >= chunk else None
            t0 = time.perf_counter()
            done, stopped = self._replay(graph, chunk, nstep, handover_live)
            if not stopped:
                self._steps(nstep - done, nstep)
                done = nstep
            self._finalize(nstep)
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

    def _replay(self, graph, chunk: int, nstep: int, handover_live: int):
        """Replay ``graph`` while whole graphs fit in ``nstep``, checking :func:`early_stop`
        between graphs; sets ``self.live`` on a hand-over.

        Returns (steps done, whether it stopped early)."""
        import warp as wp


        done = 1
        while graph is not None and nstep - done >= chunk:
            wp.capture_launch(graph)
            done += chunk
            if not (handover_live or self.retire) or nstep - done <= chunk:
                continue
            code, finish = self.code.numpy(), self.finish.numpy()
            what = early_stop(code, self.retire, handover_live, finish)
            if what == "handover":
                self.live = self._export(np.flatnonzero(undecided(code, finish)))
            if what is not None:
                return done, True
        return done, False

    def _finalize(self, nstep: int) -> None:
        """Final verdicts at the lift's end (kernel ``finalize``), counted on the device."""
        import warp as wp

        from wiregrasp_batch.kernels import lift
        from wiregrasp_batch.physics.verdicts import min_rise_m

        t_end = float(nstep * self.dt)
        wp.launch(lift.finalize, dim=self.nworld,
                  inputs=[t_end, min_rise_m(t_end, self.vp), 2.0 * self.info.wire_radius_m,
                          overflow_mask(), self.overflow, self.pen_wire, self.rise, self.finish],
                  outputs=[self.code, self.t_fail, self.t_decided, self.untrusted,
                           self.counts])

    def _export(self, worlds) -> LiveState:
        """The state of ``worlds`` (indices), as float64 host arrays."""
        d = self.d

        def g(a):
            return a.numpy()[worlds].astype(np.float64)

        return LiveState(
            worlds=worlds, step=self.step.numpy()[worlds].astype(np.int64), time=g(d.time),
            qpos=g(d.qpos),
            qvel=g(d.qvel),
            qacc_warmstart=g(d.qacc_warmstart), t_fail=g(self.t_fail),
            max_tilt=g(self.max_tilt), max_slip=g(self.max_slip), ref_rel=g(self.ref_rel),
            ref_z=g(self.ref_z), ref_quat=g(self.ref_quat), rise=g(self.rise),
            pen_bed=g(self.pen_bed), pen_wire=g(self.pen_wire),
            untrusted=(self.overflow.numpy()[worlds] & overflow_mask()) != 0,
            win_n=self.win_n.numpy()[worlds].astype(np.int64), win_pos=g(self.win_pos),
            win_quat=g(self.win_quat), win_max=g(self.win_max))

    def _read(self) -> BatchResult:
        from wiregrasp_batch.physics.verdicts import Verdict, count_verdicts

        nacon, naconmax = int(self.d.nacon.numpy()[0]), int(self.d.naconmax)
        untrusted = self.untrusted.numpy().astype(bool)
        notes = []
        if nacon > naconmax:  # the shared contact pool itself overflowed
            untrusted[:] = True
            notes.append(f"contact pool overflow: {nacon} contacts for {naconmax} slots")
        code = self.code.numpy()
        code[untrusted] = Verdict.UNSTABLE
        counts = (count_verdicts(code) if untrusted.any() else
                  {v.label: int(n) for v, n in zip(Verdict, self.counts.numpy(), strict=True)})
        return BatchResult(
            code=code, t_fail_s=self.t_fail.numpy().astype(np.float64),
            t_decided_s=self.t_decided.numpy().astype(np.float64),
            max_tilt_rad=self.max_tilt.numpy().astype(np.float64),
            max_slip_m=self.max_slip.numpy().astype(np.float64),
            rise_m=self.rise.numpy().astype(np.float64),
            pen_wire_m=self.pen_wire.numpy().astype(np.float64),
            pen_bed_m=self.pen_bed.numpy().astype(np.float64), untrusted=untrusted,
            counts=counts, notes=notes)

    def overflowed(self) -> bool:
        """Whether any world dropped contacts or constraints before its verdict was decided,
        or the shared contact pool overflowed at the last step (one host read)."""
        return bool((self.overflow.numpy() & overflow_mask()).any()
                    or int(self.d.nacon.numpy()[0]) > int(self.d.naconmax))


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
    live.untrusted[:] = b.overflowed()
    return live, int(b.code.numpy()[0]), float(b.t_fail.numpy()[0])
