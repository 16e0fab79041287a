"""results.json's combinations and ranking entries, one dict per grasp, from a validation and
its ranking. Pure: ``results`` writes them, ``answer`` picks the grasp to send among them."""

from __future__ import annotations

import numpy as np

from wiregrasp_batch.params import SimParams
from wiregrasp_batch.physics.marginal import Bands, marginal
from wiregrasp_batch.physics.verdicts import Verdict
from wiregrasp_batch.reporting.columns import TRIAL_COLUMNS


def rounded(x, scale=1.0, nd=6):
    """``x * scale`` rounded to ``nd`` digits, as results.json holds a number (None: None or
    not finite)."""
    return None if x is None or not np.isfinite(x) else round(float(x) * scale, nd)


def trial_scores(n: int, ranking) -> list:
    """Per validated grasp, a dict of ``columns.TRIAL_COLUMNS`` (``rank``: 1 = best), None values
    for grasps not ranked (and for all without a ranking)."""
    out = [dict.fromkeys(TRIAL_COLUMNS) for _ in range(n)]
    if ranking is None:
        return out
    sc = ranking.scores
    for pos, row in enumerate(sc.order):
        out[int(sc.grasp[row])] = {
            "trials": int(sc.trials[row]), "successes": int(sc.successes[row]),
            "success_probability": rounded(sc.p[row]), "p_lower": rounded(sc.p_lower[row]),
            "p_upper": rounded(sc.p_upper[row]), "rank": pos + 1,
            "worst_trial_tilt_deg": rounded(np.degrees(sc.worst_tilt_rad[row])),
            "worst_trial_slip_mm": rounded(sc.worst_slip_m[row], 1e3)}
    return out


def marginal_verdicts(result, sim):
    """(flags (n,) bool, reasons) of a validation's verdicts at ``sim``'s thresholds and
    bands (``physics.marginal``)."""
    return marginal(result.code, result.max_tilt_rad, result.max_slip_m, result.fail_spin_rad_s,
                    result.fail_drop_m_s, result.t_pickup_s,
                    np.radians(sim.tilt_threshold_deg), sim.fall_threshold_mm * 1e-3,
                    Bands.of(sim))


def validation_rows(val, prep, ranking=None, sim=None) -> list:
    """One dict per grasp, in input order (the ``combinations`` of results.json): its number
    (``grasp``: ``prep.ids``), contour indices, verdict, whether it is marginal (at ``sim``'s
    bands, default the defaults) and why, metrics, the pick-up, hook poses and, where
    ``ranking`` (``pipeline.Ranking``) ranked it, its trial scores."""
    r, p = val.result, val.poses
    scores = trial_scores(len(r.code), ranking)
    flags, why = marginal_verdicts(r, sim or SimParams())
    ids, indices = prep.ids, prep.indices
    rows = []
    for k in range(len(r.code)):
        hooks = [{"x_m": float(p.xy_m[k, h, 0]), "y_m": float(p.xy_m[k, h, 1]),
                  "yaw_rad": float(p.yaw_rad[k, h])} for h in range(4)]
        code = int(r.code[k])
        rows.append({
            "grasp": int(ids[k]),
            "indices": None if indices is None else [int(i) for i in indices[k]],
            "hooks": hooks,
            "verdict": Verdict(code).label,
            "marginal": bool(flags[k]),
            "marginal_reason": why[k],
            "t_fail_s": None if code == Verdict.SUCCESS else rounded(r.t_fail_s[k]),
            "t_decided_s": rounded(r.t_decided_s[k]),
            "max_tilt_deg": rounded(np.degrees(r.max_tilt_rad[k])),
            "max_lean_deg": rounded(np.degrees(r.max_lean_rad[k])),
            "max_yaw_deg": rounded(np.degrees(r.max_yaw_rad[k])),
            "max_slip_mm": rounded(r.max_slip_m[k], 1e3),
            "max_spin_deg_s": rounded(np.degrees(r.max_spin_rad_s[k])),
            "picked_up": bool(r.t_pickup_s[k] >= 0),
            "t_pickup_s": rounded(r.t_pickup_s[k]) if r.t_pickup_s[k] >= 0 else None,
            "pickup_height_mm": (rounded(r.pickup_height_m[k], 1e3) if r.t_pickup_s[k] >= 0
                                 else None),
            "fail_spin_deg_s": (None if code in (Verdict.SUCCESS, Verdict.UNSTABLE)
                                else rounded(np.degrees(r.fail_spin_rad_s[k]))),
            "fail_drop_mm_s": (None if code in (Verdict.SUCCESS, Verdict.UNSTABLE)
                               else rounded(r.fail_drop_m_s[k], 1e3)),
            "max_penetration_mm": None if r.pen_wire_m is None else rounded(r.pen_wire_m[k], 1e3),
            "trusted": not bool(r.untrusted[k]),
            **scores[k],
        })
    return rows


def ranking_entries(ranking, rows, size: int, robust_p_lower: float) -> list:
    """The ``ranking`` of results.json: the ``size`` best ranked grasps, best first, each with
    its number, candidate indices, nominal verdict and tilt and slip, trial scores, margin and
    whether it is robust."""
    sc = ranking.scores
    out = []
    for row in sc.order[:size]:
        r = rows[int(sc.grasp[row])]
        out.append({"grasp": r["grasp"], "indices": r["indices"],
                    "nominal_verdict": r["verdict"], "nominal_tilt_deg": r["max_tilt_deg"],
                    "nominal_slip_mm": r["max_slip_mm"],
                    **{c: r[c] for c in TRIAL_COLUMNS},
                    "margin": rounded(sc.margin[row]),
                    "robust": bool(sc.p_lower[row] >= robust_p_lower)})
    return out
