"""Scores of grasps from their trials, and the ranking. Pure NumPy.

A grasp's success probability is its share of successful trials, with the 95 % Wilson score
interval (well behaved at 0 and K successes, where the normal approximation collapses to a
point). Its margin is how far its successful trials stayed from failing: the least, over them,
of ``1 - drop / fall threshold`` and ``1 - tilt / tilt threshold`` (1: no drop and no tilt, 0:
at a threshold). The failed trials are counted by the probability already; a grasp with no
success has no margin (NaN). The ranking orders by the interval's lower bound, then by margin:
a grasp proven more often, then one further from its limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.physics.verdicts import Verdict

Z_95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal
ROBUST_P_LOWER = 0.9  # a grasp whose interval's lower bound is at least this is robust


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
    trials, successes : (G,) int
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


def score_trials(grasp, code, tilt_rad, slip_m, fall_m: float, tilt_thr_rad: float) -> GraspScores:
    """Score G grasps from the outcome of their K trials each.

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
    """
    code = np.asarray(code)
    ok = code == Verdict.SUCCESS
    g, k = code.shape
    n = np.full(g, k, np.int64)
    s = ok.sum(axis=1).astype(np.int64)
    lo, hi = wilson_interval(s, n) if k else (np.zeros(g), np.ones(g))
    with np.errstate(invalid="ignore", divide="ignore"):
        p = s / n
        worst_slip = np.where(ok, slip_m, -np.inf).max(axis=1, initial=-np.inf)
        worst_tilt = np.where(ok, tilt_rad, -np.inf).max(axis=1, initial=-np.inf)
    none = s == 0
    worst_slip[none], worst_tilt[none] = np.nan, np.nan
    margin = margins(worst_tilt, worst_slip, fall_m, tilt_thr_rad)
    return GraspScores(grasp=np.asarray(grasp, np.int64), trials=n, successes=s, p=p,
                       p_lower=lo, p_upper=hi, worst_slip_m=worst_slip,
                       worst_tilt_rad=worst_tilt, margin=margin,
                       order=rank_order(lo, margin))


def rank_order(p_lower, margin):
    """Rows best first: by ``p_lower`` descending, then ``margin`` descending (NaN last), then
    by row (stable)."""
    m = np.where(np.isfinite(margin), margin, -np.inf)
    return np.lexsort((np.arange(len(m)), -m, -np.asarray(p_lower)))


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


def robust_count(scores: GraspScores) -> int:
    """Ranked grasps whose interval's lower bound is at least :data:`ROBUST_P_LOWER`."""
    return int(np.count_nonzero(scores.p_lower >= ROBUST_P_LOWER))
