"""The answer of a run: which grasp to send, or why there is none, and its sentence and
pictures. Pure (the pictures are arrays; ``results.write_validation`` writes them).

The grasp to send is the best-ranked grasp that succeeded in the nominal lift (the ranking's
order, ``physics.ranking.ORDER_KEY``); without a ranking (``--trials 0``) the nominal success
with the least tilt + slip that is not marginal (``physics/marginal.py``: a marginal success is
sent only once trials have tested it). A part where no grasp succeeded nominally has none: its
``best`` is None and ``no_best`` counts the failures by mode; so has a part without a ranking
whose every success is marginal.
"""

from __future__ import annotations

import numpy as np

from wiregrasp_batch.params import SimParams
from wiregrasp_batch.physics import race
from wiregrasp_batch.physics.ranking import trials_for_robust, wilson_interval
from wiregrasp_batch.physics.verdicts import Verdict, count_verdicts
from wiregrasp_batch.reporting.combinations import TRIAL_COLUMNS, marginal_verdicts
from wiregrasp_batch.reporting.exports import (
    grasp_document,
    grasp_entry,
    grasp_hooks,
    placement_of,
)
from wiregrasp_batch.reporting.figures import failure_modes_figure, grasp_figure

FAILURE_MODES = tuple(v.label for v in Verdict if v != Verdict.SUCCESS)


def _least_tilt_and_slip(val, among) -> int:
    """Of the validated grasps ``among`` (indices), the one with the least tilt (degrees) +
    slip (mm)."""
    r = val.result
    score = np.degrees(r.max_tilt_rad) + 1e3 * r.max_slip_m
    score = np.where(np.isfinite(score), score, np.inf)
    return int(among[np.argmin(score[among])])


def choose_best(val, ranking, sim=None) -> int | None:
    """Index (among the validated grasps) of the grasp to send: the best-ranked nominal
    success, else (no ranking) the nominal success with the least tilt + slip whose verdict
    is not marginal at ``sim``'s bands (``params.SimParams``, default the defaults); None when
    there is none."""
    ok = np.flatnonzero(val.result.code == Verdict.SUCCESS)
    if not len(ok):
        return None
    if ranking is not None and len(ranking.scores):
        sc = ranking.scores
        ranked = sc.grasp[sc.order]
        good = ranked[np.isin(ranked, ok)]
        if len(good):
            return int(good[0])
    flags, _ = marginal_verdicts(val.result, sim or SimParams())
    sure = ok[~flags[ok]]
    return _least_tilt_and_slip(val, sure) if len(sure) else None


def shown_grasp(val, ranking, sim=None) -> int:
    """The grasp scene.xml shows: the one to send, else the one with the least tilt + slip of
    all."""
    best = choose_best(val, ranking, sim)
    return best if best is not None else _least_tilt_and_slip(val, np.arange(len(val.result.code)))


def failure_counts(val) -> dict:
    """Grasps by failure mode: ``{"fall": n, "tilt": n, "unstable": n}``."""
    counts = count_verdicts(val.result.code)
    return {m: counts[m] for m in FAILURE_MODES}


def best_and_reason(val, rows, prep, ranking, config, summary) -> tuple:
    """results.json's ``best`` and ``no_best``: one of them is None.

    ``best``: the grasp to send (:func:`choose_best`): its number, contour indices, nominal
    verdict, tilt and slip, trial scores (rank, trials, successes, p, p_lower, p_upper, robust,
    worst successful trial's tilt and slip; None without a ranking), the part's placement and
    its hooks as ``best_grasp.json`` holds them (``exports.grasp_hooks``). ``no_best``: the
    reason and the failures by mode.

    Parameters
    ----------
    val : physics.validate.Validation or None
        None: a part without a valid quadruple.
    rows : list of dict
        results.json's combinations (``results.validation_rows``).
    prep : pipeline.Prepared
    ranking : pipeline.Ranking or None
    config : params.Config
    summary : dict
        results.json's summary (its ``no_grasp_reason``).
    """
    if val is None:
        return None, {"reason": f"no valid quadruple: {summary['no_grasp_reason']}",
                      "counts": dict.fromkeys(FAILURE_MODES, 0)}
    k = choose_best(val, ranking, config.sim)
    if k is None:
        counts = failure_counts(val)
        n = len(val.result.code)
        ok = int(np.count_nonzero(val.result.code == Verdict.SUCCESS))
        if ok:
            return None, {"reason": f"each of the {ok} nominal successes is marginal (near a "
                                    f"threshold): rank them with trials (--trials) before "
                                    f"sending one", "counts": counts}
        return None, {"reason": f"none of the {n} grasps validated succeeded in the nominal "
                                f"lift ({_counts_text(counts)})", "counts": counts}
    row = rows[k]
    robust = (None if row["p_lower"] is None
              else bool(row["p_lower"] >= config.trials.robust_p_lower))
    hooks = grasp_hooks(prep.part, config.plan, config.scene, val.poses.xy_m[k],
                        val.poses.yaw_rad[k], row["grasp"])
    return {"grasp": row["grasp"], "indices": row["indices"],
            "nominal_verdict": row["verdict"], "nominal_tilt_deg": row["max_tilt_deg"],
            "nominal_slip_mm": row["max_slip_mm"], **{c: row[c] for c in TRIAL_COLUMNS},
            "robust": robust,
            "placement": placement_of(prep.part, config.plan), "hooks": hooks,
            "file": "best_grasp.json"}, None


def grasp_file(prep, val, ranking, config, k: int | None = None) -> dict:
    """The grasp file (``best_grasp.json``'s document, ``exports.grasp_document``) of validated
    grasp ``k`` of ``prep`` (default: the grasp to send, :func:`choose_best`), with its trials
    from ``ranking`` (None: not ranked).

    Parameters
    ----------
    prep : pipeline.Prepared
    val : physics.validate.Validation
        ``prep``'s nominal lifts.
    ranking : pipeline.Ranking or None
    config : params.Config
    k : int, optional
        The grasp's index among the validated ones (not its number: ``prep.ids[k]`` is).

    Raises
    ------
    ValueError
        ``k`` not given and no grasp succeeded nominally.
    """
    if k is None:
        k = choose_best(val, ranking, config.sim)
        if k is None:
            raise ValueError("no grasp to send (none succeeded in the nominal lift, or every "
                             "success is marginal and not ranked): none to write")
    number = int(prep.ids[k])
    hooks = grasp_hooks(prep.part, config.plan, config.scene, val.poses.xy_m[k],
                        val.poses.yaw_rad[k], number)
    scores, level = None, None
    if ranking is not None and len(ranking.scores):
        sc = ranking.scores
        rows = np.flatnonzero(sc.grasp == k)
        if len(rows):
            r = int(rows[0])
            scores = {"p_lower": round(float(sc.p_lower[r]), 6),
                      "successes": int(sc.successes[r]), "trials": int(sc.trials[r])}
            level = ranking.robust_p_lower
    body = prep.body
    sha = prep.sha256 if body is None else body.file_sha256
    return grasp_document(prep.path, sha, body, placement_of(prep.part, config.plan),
                          [grasp_entry(number, hooks, scores, level)], config.scene.bed)


def _counts_text(counts) -> str:
    return ", ".join(f"{m} {counts[m]}" for m in FAILURE_MODES)


def race_message(r: dict) -> str:
    """The ranking's sentence from the summary's ``ranking`` (``results.ranking_summary``):
    'grasp N: robust, p >= 0.9 after k trials', or 'no grasp reached robust within the budget;
    best p_lower = ...' and why the race ended there."""
    lead, level = r["leader"], r["robust_p_lower"]
    if lead is None:
        return "no grasp to rank (no nominal success)"
    if r["outcome"] == race.ROBUST:
        return f"grasp {lead['grasp']}: robust, p >= {level:g} after {lead['trials']} trials"
    why = {race.UNREACHABLE: f"no grasp left can reach {level:g}: every one's upper bound is "
                             f"below it",
           race.MAX_TRIALS: f"the leader has --max-trials {r['max_trials']}",
           race.BUDGET: f"--trial-budget {r['trial_budget']} lifts spent",
           race.NOTHING: "no grasp left in the race"}.get(r["outcome"])
    if r["outcome"] == race.FIXED:
        k = r["trials"]
        best = float(wilson_interval([k], [k])[0][0])
        why = (f"--fixed-trials: {k} trials give at most {best:.2f}, --trials "
               f"{trials_for_robust(level)} can reach {level:g}" if best < level
               else f"--fixed-trials: one round of {k} trials")
    return (f"no grasp reached robust within the budget; best p_lower = {lead['p_lower']:.2f} "
            f"(grasp {lead['grasp']}, {lead['successes']}/{lead['trials']} trials; {why})")


def best_figure(val, part, row: dict, k: int):
    """best_grasp.png: top and side views of validated grasp ``k`` on ``part`` (``row``: its
    row of results.json), titled with its number, nominal and worst-trial tilt and slip,
    trials."""
    note = None
    if row["rank"] is not None:
        worst = ("" if row["worst_trial_tilt_deg"] is None else
                 f"; worst successful trial: tilt {row['worst_trial_tilt_deg']:.2f} deg, slip "
                 f"{row['worst_trial_slip_mm']:.3f} mm")
        note = (f"rank {row['rank']}: {row['successes']}/{row['trials']} trials succeeded, p = "
                f"{row['success_probability']:.2f} (95 % interval {row['p_lower']:.2f}-"
                f"{row['p_upper']:.2f}){worst}")
    return grasp_figure(val, k, part, note=note, grasp_id=row["grasp"],
                        title_prefix="best grasp")


def failure_figure(val, part, rows, no_best: dict):
    """failures.png: every validated grasp's hooks on the part's top view, coloured by its
    failure mode, and the counts; no grasp is called best."""
    return failure_modes_figure(val, part, [r["verdict"] for r in rows], no_best["counts"],
                                f"no grasp to send: {no_best['reason']}")
