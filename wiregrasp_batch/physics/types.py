"""Result types shared by the simulation backends (Warp and MuJoCo C). Pure data."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class BatchResult:
    """Per-world outcome of one batch (any backend).

    Attributes
    ----------
    code : (n,) int32
        Final verdict codes (verdicts.NONE/FALL/TILT/UNSTABLE).
    t_fail_s, max_tilt_rad, max_slip_m, rise_m : (n,) float64
        Failure time (s), largest tilt (rad) and slip (m) up to the decision (a failure, an
        early success, or the end), and the part's rise at the last judged step (m).
    max_lean_rad, max_yaw_rad : (n,) float64
        The largest lean (tip of the vertical) and yaw (turn about it) of the part's rotation
        since settling, up to the decision, rad (``verdicts.lean_yaw``; ``max_tilt_rad`` is the
        paper's total rotation).
    t_decided_s : (n,) float64
        When the verdict was decided, s: the failure, the early success (steady state
        proven), or the end of the lift.
    pen_wire_m, pen_bed_m : (n,) float64 or None
        Deepest part-wire and part-bed penetration, m (None where not measured).
    untrusted : (n,) bool
        Worlds whose simulation could not be trusted (overflow, deep penetration).
    counts : dict
        Verdict name -> count, reduced on the device.
    """

    code: np.ndarray
    t_fail_s: np.ndarray
    t_decided_s: np.ndarray
    max_tilt_rad: np.ndarray
    max_slip_m: np.ndarray
    max_lean_rad: np.ndarray
    max_yaw_rad: np.ndarray
    rise_m: np.ndarray
    pen_wire_m: np.ndarray | None
    pen_bed_m: np.ndarray | None
    untrusted: np.ndarray
    counts: dict
    timings_s: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


@dataclass
class LiveState:
    """The undecided worlds of a batch handed from one backend to another mid-lift.

    Attributes
    ----------
    worlds : (k,) int
        Their indices in the batch (the grasps they run).
    step : (k,) int
        Steps of its lift each world has done.
    time : (k,) float64
        Each world's time, s (``step * timestep`` up to the backend's rounding: MuJoCo C and
        Warp add the timestep step by step).
    qpos, qvel, qacc_warmstart : (k, nq), (k, nv), (k, nv) float64
    t_fail, max_tilt, max_slip, ref_rel, ref_z, rise, pen_bed, pen_wire : (k,) float64
        Verdict state (as ``verdicts.VerdictTracker``), SI units.
    max_lean_yaw : (k, 2) float64
    ref_quat : (k, 4) float64
    untrusted : (k,) bool
        Already untrusted (a buffer overflowed) on the first backend.
    win_n : (k,) int
    win_pos : (k, 3) float64
    win_quat, win_max : (k, 4) float64
        The early success rule's window (as ``verdicts.VerdictTracker``).
    """

    worlds: np.ndarray
    step: np.ndarray
    time: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    qacc_warmstart: np.ndarray
    t_fail: np.ndarray
    max_tilt: np.ndarray
    max_slip: np.ndarray
    max_lean_yaw: np.ndarray
    ref_rel: np.ndarray
    ref_z: np.ndarray
    ref_quat: np.ndarray
    rise: np.ndarray
    pen_bed: np.ndarray
    pen_wire: np.ndarray
    untrusted: np.ndarray
    win_n: np.ndarray
    win_pos: np.ndarray
    win_quat: np.ndarray
    win_max: np.ndarray

    def take(self, rows) -> LiveState:
        """The state of some of these worlds (rows: indices into this state)."""
        import dataclasses

        rows = np.asarray(rows)
        return LiveState(**{f.name: np.asarray(getattr(self, f.name))[rows]
                            for f in dataclasses.fields(self)})
