"""Marginal verdicts: those a small change of the model could flip. Pure.

A lift's verdict is a threshold crossed or not, so a grasp whose part ends near a threshold,
or crosses one slowly, is decided by what the model resolves least well: float32 against
float64, half the timestep, the exact step at which the tips meet a curved underside. Such a
verdict is the model's answer, not the cell's, and is said to be **marginal**:

* a **success** whose largest tilt came within ``SimParams.marginal_tilt_deg`` of the tilt
  threshold, or whose largest drop since the pick-up came within ``marginal_slip_mm`` of the fall
  threshold;
* a **tilt** that crossed its threshold turning slower than ``marginal_spin_deg_s`` (it crept
  over it rather than toppling), a **fall** after the pick-up that crossed its threshold
  sliding down slower than ``marginal_drop_mm_s`` relative to the wires (it slid past it rather
  than dropping).

A part never picked up, and an untrusted simulation (unstable), are never marginal: the first is
geometry (no tip reached under it), the second is not a verdict on the grasp. The bands'
defaults come from lifts of the shipped parts run twice under a changed model
(docs/performance.md, "Marginal verdicts"): they hold the verdicts that changed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.physics.codes import Verdict


@dataclass(frozen=True)
class Bands:
    """How near a threshold, or how slowly across it, makes a verdict marginal, SI units.

    Attributes
    ----------
    tilt_rad, slip_m : float
        A success within this of the tilt (rad) or fall (m) threshold.
    spin_rad_s, drop_m_s : float
        A tilt crossing its threshold slower than this (rad/s), a fall slower than this
        (m/s, downwards relative to the wires).
    """

    tilt_rad: float
    slip_m: float
    spin_rad_s: float
    drop_m_s: float

    @classmethod
    def of(cls, sim) -> Bands:
        """The bands of ``params.SimParams``."""
        return cls(tilt_rad=math.radians(sim.marginal_tilt_deg),
                   slip_m=sim.marginal_slip_mm * 1e-3,
                   spin_rad_s=math.radians(sim.marginal_spin_deg_s),
                   drop_m_s=sim.marginal_drop_mm_s * 1e-3)


def marginal(code, max_tilt_rad, max_slip_m, fail_spin_rad_s, fail_drop_m_s, t_pickup_s,
             tilt_rad: float, fall_m: float, bands: Bands):
    """Which verdicts are marginal, and why.

    Parameters
    ----------
    code : (n,) int
        Final verdicts (``codes.Verdict``).
    max_tilt_rad, max_slip_m : (n,) float
        Largest tilt and drop since the pick-up, up to the decision.
    fail_spin_rad_s, fail_drop_m_s : (n,) float
        The part's angular speed and its speed downwards relative to the wires at the failure.
    t_pickup_s : (n,) float
        When the part was picked up (negative: never).
    tilt_rad, fall_m : float
        The thresholds.

    Returns
    -------
    flags : (n,) bool
    reasons : list of str or None
        Per grasp, why it is marginal (None where it is not).
    """
    code = np.asarray(code)
    tilt, slip = np.asarray(max_tilt_rad, float), np.asarray(max_slip_m, float)
    spin, drop = np.asarray(fail_spin_rad_s, float), np.asarray(fail_drop_m_s, float)
    picked = np.asarray(t_pickup_s, float) >= 0
    with np.errstate(invalid="ignore"):
        near_tilt = (code == Verdict.SUCCESS) & (tilt >= tilt_rad - bands.tilt_rad)
        near_fall = (code == Verdict.SUCCESS) & (slip >= fall_m - bands.slip_m)
        crept = (code == Verdict.TILT) & (spin < bands.spin_rad_s)
        slid = (code == Verdict.FALL) & picked & (drop < bands.drop_m_s)
    reasons = []
    for k in range(len(code)):
        why = []
        if near_tilt[k]:
            why.append(f"tilt {math.degrees(tilt[k]):.2f} of {math.degrees(tilt_rad):g} deg")
        if near_fall[k]:
            why.append(f"drop {slip[k] * 1e3:.2f} of {fall_m * 1e3:g} mm")
        if crept[k]:
            why.append(f"crept past the tilt threshold at {math.degrees(spin[k]):.2f} deg/s")
        if slid[k]:
            why.append(f"slid past the fall threshold at {drop[k] * 1e3:.2f} mm/s")
        reasons.append("; ".join(why) if why else None)
    return near_tilt | near_fall | crept | slid, reasons
