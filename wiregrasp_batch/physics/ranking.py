"""Scores of grasps from their trials, and the ranking. Pure NumPy.

A grasp's success probability is its share of successful trials, with the 95 % Wilson score
interval (well behaved at 0 and K successes, where the normal approximation collapses to a
point). Its margin is how far its successful trials stayed from failing: the least, over them,
of ``1 - drop / fall threshold`` and ``1 - tilt / tilt threshold`` (1: no drop and no tilt, 0:
at a threshold). The failed trials are counted by the probability already; a grasp with no
success has no margin (NaN). The ranking orders by :data:`ORDER_KEY`: the interval's lower
bound, then the margin, then the grasp's number: a grasp proven more often, then one further
from its limits, then the lower number (grasps tried under the same trials and equal in both
are the same grasp to a cell).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.physics.verdicts import Verdict

Z_95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal
ROBUST_P_LOWER = 0.9  # default robust level: the interval's lower bound at least this
ORDER_KEY = ("p_lower (the 95 % Wilson lower bound of the success probability), then margin "
             "(the worst successful trial's distance from the fall and tilt thresholds), then "
             "grasp number, lowest first")


def wilson_interval(successes, trials, z: float = Z_95):
    """The Wilson score interval of a binomial proportion.

    Parameters
    ----------
    successes, trials : (n,) int
        Successes of ``trials`` each (trials > 0).

    Returns
    -------
    (lower, upper) : (n,) float64 each
    """
    k = np.asarray(successes, np.float64)
    n = np.asarray(trials, np.float64)
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def margins(tilt_rad, slip_m, fall_m: float, tilt_thr_rad: float):
    """Per world, its distance from failing: min(1 - slip / fall_m, 1 - tilt / tilt_thr),
    same shape as ``tilt_rad`` / ``slip_m`` (rad, m)."""
    return np.minimum(1.0 - np.asarray(slip_m) / fall_m, 1.0 - np.asarray(tilt_rad) /
                      tilt_thr_rad)


@dataclass(frozen=True)
class GraspScores:
    """Scores of G grasps from K trials each.

    Attributes
    ----------
    grasp : (G,) int
        Index of each scored grasp among the validated ones.
    ids : (G,) int
        Each scored grasp's number (``pipeline.Prepared.ids``), the last key of the order.
    trials, successes : (G,) int
        Trials run and succeeded per grasp (trials may differ: a race stops some early).
    p, p_lower, p_upper : (G,) float64
        Success probability and its 95 % Wilson interval.
    worst_slip_m, worst_tilt_rad : (G,) float64
        Largest drop (m, beyond the tip gap) and tilt (rad) over the successful trials (NaN
        where none).
    margin : (G,) float64
        :func:`margins` at those worst values (NaN where no success).
    order : (G,) int
        Rows best first (:func:`rank_order`).
    """

    grasp: np.ndarray
    ids: np.ndarray
    trials: np.ndarray
    successes: np.ndarray
    p: np.ndarray
    p_lower: np.ndarray
    p_upper: np.ndarray
    worst_slip_m: np.ndarray
    worst_tilt_rad: np.ndarray
    margin: np.ndarray
    order: np.ndarray

    def __len__(self) -> int:
        return len(self.grasp)


def score_trials(grasp, code, tilt_rad, slip_m, fall_m: float, tilt_thr_rad: float,
                 ran=None, ids=None) -> GraspScores:
    """Score G grasps from the outcome of their trials.

    Parameters
    ----------
    grasp : (G,) int
        The grasps' indices among the validated ones.
    code : (G, K) int
        Verdict codes of the trials.
    tilt_rad, slip_m : (G, K) float
        Largest tilt (rad) and drop (m) of each trial.
    fall_m, tilt_thr_rad : float
        The fall and tilt thresholds (m, rad).
    ran : (G, K) bool, optional
        Which trials were run (default: all); the others are ignored.
    ids : (G,) int, optional
        The grasps' numbers, the order's last key (default: ``grasp``).
    """
    code = np.asarray(code)
    g, k = code.shape
    ran = np.ones((g, k), bool) if ran is None else np.asarray(ran, bool)
    ok = (code == Verdict.SUCCESS) & ran
    n = ran.sum(axis=1).astype(np.int64)
    s = ok.sum(axis=1).astype(np.int64)
    lo, hi = np.zeros(g), np.ones(g)
    some = n > 0
    if some.any():
        lo[some], hi[some] = wilson_interval(s[some], n[some])
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(some, s / np.maximum(n, 1), np.nan)
        worst_slip = np.where(ok, slip_m, -np.inf).max(axis=1, initial=-np.inf)
        worst_tilt = np.where(ok, tilt_rad, -np.inf).max(axis=1, initial=-np.inf)
    none = s == 0
    worst_slip[none], worst_tilt[none] = np.nan, np.nan
    margin = margins(worst_tilt, worst_slip, fall_m, tilt_thr_rad)
    grasp = np.asarray(grasp, np.int64)
    ids = grasp if ids is None else np.asarray(ids, np.int64)
    return GraspScores(grasp=grasp, ids=ids, trials=n, successes=s, p=p,
                       p_lower=lo, p_upper=hi, worst_slip_m=worst_slip,
                       worst_tilt_rad=worst_tilt, margin=margin,
                       order=rank_order(lo, margin, ids))


def rank_order(p_lower, margin, ids=None):
    """Rows best first (:data:`ORDER_KEY`): by ``p_lower`` descending, then ``margin``
    descending (NaN last), then by ``ids`` ascending (default: the row)."""
    m = np.where(np.isfinite(margin), margin, -np.inf)
    ids = np.arange(len(m)) if ids is None else np.asarray(ids)
    return np.lexsort((ids, -m, -np.asarray(p_lower)))


def nominal_candidates(code, tilt_rad, slip_m, fall_m: float, tilt_thr_rad: float,
                       top: int):
    """The nominal successes to rank: at most ``top`` of them, largest nominal margin first
    (ties by index). (n,) arrays of the nominal validation in; (<= top,) int indices out."""
    ok = np.flatnonzero(np.asarray(code) == Verdict.SUCCESS)
    m = margins(np.asarray(tilt_rad)[ok], np.asarray(slip_m)[ok], fall_m, tilt_thr_rad)
    m = np.where(np.isfinite(m), m, -np.inf)
    return ok[np.lexsort((ok, -m))][:top]


def trials_for_robust(p_lower: float = ROBUST_P_LOWER, z: float = Z_95) -> int:
    """Fewest trials whose Wilson lower bound can reach ``p_lower`` (all of them succeeding:
    K / (K + z^2) >= p_lower); 35 for 0.9."""
    return int(np.ceil(p_lower * z * z / (1.0 - p_lower) - 1e-9))


def robust_count(scores: GraspScores, p_lower: float = ROBUST_P_LOWER) -> int:
    """Ranked grasps whose interval's lower bound is at least ``p_lower``."""
    return int(np.count_nonzero(scores.p_lower >= p_lower))
