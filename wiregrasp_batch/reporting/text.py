"""What the commands print, as lines of text: a plan's line, the Table III-style summary of
``run`` and ``validate`` and its answer from results.json's document, a file's bodies. Pure: the
commands print them."""

from __future__ import annotations

import os

from wiregrasp_batch.files import as_text
from wiregrasp_batch.reporting.colliders import collider_lines
from wiregrasp_batch.reporting.exports import hooks_table
from wiregrasp_batch.reporting.results import FAILURE_PICTURE


def summary_lines(name: str, summary: dict) -> list:
    """The Table III-style summary of one part (``summary``: results.json's)."""
    if summary.get("no_grasp_reason"):
        return [f"{name}  (no valid quadruple: nothing to validate)",
                f"  number of valid candidate points  {summary['n_candidates']}",
                "  number of valid combinations      0",
                f"  no grasp: {summary['no_grasp_reason']}"] + collider_lines(summary)
    rows = [("number of valid candidate points", "-" if summary["n_candidates"] is None
             else summary["n_candidates"]),
            ("number of valid combinations", summary["n_combinations"]
             if summary.get("n_valid_combinations") in (None, summary["n_combinations"])
             else f"{summary['n_valid_combinations']} ({summary['n_combinations']} validated: "
                  f"a seeded subset)"),
            ("number of cases falling", summary["n_fall"] if not summary.get("n_never_picked_up")
             else f"{summary['n_fall']} ({summary['n_never_picked_up']} never picked up)"),
            ("number of cases tilting", summary["n_tilt"]),
            ("number of cases unstable", summary["n_unstable"]),
            ("number of success combinations", summary["n_success"]
             if not summary.get("early_success") else
             f"{summary['n_success']} ({summary['n_success_decided_early']} proven steady "
             f"before the lift's end)"),
            ("success rate", "-" if summary["success_rate"] is None
             else f"{100 * summary['success_rate']:.1f} %" + _marginal_text(summary))]
    r = summary.get("ranking")
    if r:
        rows.append((f"robust successes (lower bound >= {r['robust_p_lower']:g})",
                     f"{r['n_robust']} of {r['n_ranked']} ranked"))
    width = max(len(k) for k, _ in rows)
    rate, sim_s = summary.get("grasps_per_s"), summary.get("simulate_seconds")
    bed = f"from {summary['bed']}, " if summary.get("bed") else ""
    lines = [f"{name}  ({bed}{summary['backend']} on {summary['device']}, "
             f"{summary['sim_seconds']:g} s simulated at dt {summary['timestep_s']:g} s, "
             f"{summary['wall_seconds']:.1f} s wall"
             + ("" if rate is None else
                f"; the lifts {sim_s:.1f} s, {rate:.3g} grasps/s") + ")"]
    lines += [f"  {k:<{width}}  {v}" for k, v in rows]
    pen = summary["max_rest_penetration_mm"]
    if pen is not None:
        lim = summary["penetration_limit_mm"]
        lines.append(f"  {'max wire penetration (mm)':<{width}}  {pen:.4f} (the tips meeting "
                     f"the part at pick-up; untrusted above {lim:g})")
    lines += collider_lines(summary)
    lines += [f"  note: {n}" for n in summary["notes"]]
    return lines


def _marginal_text(summary: dict) -> str:
    """', 6.3 % of the grasps marginal (2.1 % successes)' after the success rate, where any
    verdict is marginal (``physics/marginal.py``)."""
    n, m = summary["n_combinations"], summary.get("n_marginal") or 0
    if not n or not m:
        return ""
    ms = summary.get("n_marginal_success") or 0
    return (f", {100 * m / n:.1f} % of the grasps marginal ({100 * ms / n:.1f} % successes, "
            f"{100 * (m - ms) / n:.1f} % failures)")


def ranking_lines(summary: dict, ranking: list, n_show: int = 3) -> list:
    """The race's sentence, rounds, order key and best grasps (``ranking``: results.json's
    ``ranking``), under the summary."""
    r = summary.get("ranking")
    if r is None:
        return []
    rounds = ", then ".join(f"{x['grasps']} x {x['trials']}" for x in r["rounds"]) or "none"
    lines = [f"  ranking: {r['message']}",
             f"    race: {r['n_ranked']} grasps, rounds of grasps x trials {rounds}: "
             f"{r['n_trials']} trial lifts in {r['wall_seconds']:.1f} s"
             + (f" on {r['backend']}" if r["backend"] else ""),
             f"    order: {r['order_key']}"]
    for e in ranking[:n_show]:
        worst = ("" if e["worst_trial_tilt_deg"] is None else
                 f", worst trial tilt {e['worst_trial_tilt_deg']:.2f} deg slip "
                 f"{e['worst_trial_slip_mm']:.3f} mm")
        lines.append(
            f"    {e['rank']}. grasp {e['grasp']}: {e['successes']}/{e['trials']} succeeded, "
            f"p {e['success_probability']:.2f} (95 % interval {e['p_lower']:.2f}-"
            f"{e['p_upper']:.2f}), margin " + ("-" if e["margin"] is None else
                                               f"{e['margin']:.2f}")
            + f"; nominal tilt {e['nominal_tilt_deg']:.2f} deg slip "
              f"{e['nominal_slip_mm']:.3f} mm{worst}")
    lines += [f"  note (trials): {n}" for n in r["notes"]]
    return lines


def robust_text(robust, p_lower=None, trials=None) -> str:
    """'robust', 'not robust' or 'not ranked', with the lower bound and trials where
    ranked."""
    word = {True: "robust", False: "not robust", None: "not ranked"}[robust]
    if p_lower is None:
        return word
    return word + f", p_lower {p_lower:.2f}" + ("" if trials is None else
                                                 f" after {trials} trials")


def answer_lines(doc: dict) -> list:
    """The answer: the grasp (robust or not) with its four hooks in the STL's frame and on the
    bed, or why there is none (``doc``: results.json)."""
    best = doc.get("best")
    if best is None:
        reason = (doc.get("no_best") or {}).get("reason", "no grasp")
        return [f"  no grasp to send: {reason}"]
    verb = "grasp found, NOT robust:" if best["robust"] is False else "send"
    how = robust_text(best["robust"], best["p_lower"], best["trials"])
    head = (f"  {verb} grasp {best['grasp']} ({how}): its hooks, the wire's axis at the bend "
            f"and the tip's direction; {best['file']} holds them")
    return [head] + ["    " + line for line in hooks_table(best["hooks"], best["placement"])]


def _other_orientation(orientation: str) -> str:
    return "as-is" if orientation == "flat" else "flat"


def advice_line(doc: dict) -> str | None:
    """What to do about a grasp that is not robust (``doc``: results.json; None for a robust
    or unranked grasp, or none): try more trials where they can still reach the robust level
    (the option that ended the race), else another orientation."""
    best = doc.get("best")
    if best is None or best["robust"] is not False:
        return None
    r = doc["summary"].get("ranking") or {}
    level = r.get("robust_p_lower", 0.9)
    more = {"max_trials": f"more trials (--max-trials {2 * r.get('max_trials', 256)})",
            "budget": f"more trials (--trial-budget {2 * r.get('trial_budget', 16000)})",
            "fixed": "the race instead of --fixed-trials (or --trials 35 or more)"}.get(
        r.get("outcome"))
    orient = _other_orientation((doc.get("params") or {}).get("plan", {}).get("orientation",
                                                                              "as-is"))
    tries = (f"try {more}, or another orientation (--orientation {orient})" if more else
             f"more trials cannot reach {level:g}: try another orientation (--orientation "
             f"{orient}) or more grasps in the race (--rank-top)")
    return (f"not robust: grasp {best['grasp']} succeeded in {best['successes']} of "
            f"{best['trials']} trials (p_lower {best['p_lower']:.2f} < {level:g}), exit status "
            f"4: do not send it unattended; {tries}")


def bodies_advice(rows: list, orientation: str) -> str:
    """The last line of a file whose bodies' grasps are not all robust (``rows``: bodies.json's
    rows of those)."""
    names = ", ".join(f"{r['dir']} (p_lower {r['best_p_lower']:.2f})" for r in rows)
    return (f"not robust: {names}, exit status 4: do not send them unattended; see each "
            f"body's summary in its results.json, try more trials (--max-trials) or another "
            f"orientation (--orientation {_other_orientation(orientation)})")


def units_line(unit: str, extents, scale_to_m: float) -> str:
    """The unit ``--units auto`` chose, from the whole file's extents (3,) (file units), and
    the size it gives (``scale_to_m``: that unit's)."""
    e = extents
    mm = " x ".join(f"{1e3 * scale_to_m * v:.2f}" for v in e)
    return (f"units: auto -> {unit} (extents {e[0]:.4g} x {e[1]:.4g} x {e[2]:.4g} in file "
            f"units: {mm} mm)")


def _quads_text(plan) -> str:
    n, n_valid = len(plan.quadruples), plan.n_valid_quadruples or len(plan.quadruples)
    if n_valid > n:
        return f"{n_valid} valid quadruples ({n} kept: --max-quadruples)"
    return f"{n} valid quadruples"


def moved_text(m) -> str:
    """A copy's motion (``planning.copies.PartMotion``) for a person: offset in mm, and the
    turn where there is one."""
    off = ", ".join(f"{1e3 * v:.4g}" for v in m.offset_m)
    turn = m.to_dict()["rotation_deg"]
    return f"moved ({off}) mm" + (f", turned {turn:.4g} deg" if turn else "")


def plan_line(label: str, plan, copy_of: int | None = None) -> str:
    """A planned part (``label``: its file and body) in one line, and lines for a plan that
    was refined or has no grasp; for a copy of body ``copy_of``, its motion."""
    c = plan.candidates.counts()
    if plan.moved_by is not None:
        return (f"{label}: copy of body_{copy_of} ({moved_text(plan.moved_by)}): its plan "
                f"moved, {_quads_text(plan)}")
    line = (f"{label}: {len(plan.candidates.xy_m)} points ({c['concave']} concave, "
            f"{c['flat']} flat, {c['convex']} convex), {_quads_text(plan)}, "
            f"centroid from {plan.centroid_source.replace('_', ' ')}, "
            f"{plan.timings_s['total']:.2f} s")
    if plan.refined is not None:
        r = plan.refined
        line += (f"\n  none at {r['n_coarse']} points ({r['coarse_no_grasp']}): "
                 f"{r['n_fine']} points thinned to these")
    if plan.no_grasp is not None:
        line += f"\n  no grasp: {plan.no_grasp.message}"
    return line


def validation_lines(label: str, doc: dict, out_dir: str) -> list:
    """``run``'s and ``validate``'s printed result of a part (``doc``: its results.json, in
    ``out_dir``): the summary, the ranking, the answer and the files written."""
    summary = doc["summary"]
    lines = (summary_lines(label, summary) + ranking_lines(summary, doc["ranking"] or [])
             + answer_lines(doc))
    files = ""
    if summary["n_combinations"]:
        files = (", scene.xml, best_grasp.png, best_grasp.json" if doc["best"] is not None
                 else f", scene.xml, {FAILURE_PICTURE}")
    path = as_text(os.path.join(out_dir, "results.json"))
    advice = advice_line(doc)
    return lines + [f"wrote {path}, combinations.csv{files}"] + ([advice] if advice else [])


def bodies_lines(name: str, rows: list, n_copies: int) -> list:
    """A file of several bodies: its count (``n_copies`` of them copies), then one line per
    body (``rows``: bodies.json's, with the validation counts where ``run`` made them)."""
    lines = [f"{name}: {len(rows)} bodies" + (f", {n_copies} of them copies of another "
                                              f"(computed once, moved)" if n_copies else "")]
    for r in rows:
        copy = "" if r["copy_of"] is None else f" (copy of body_{r['copy_of']})"
        what = (f"{r['n_quadruples']} valid quadruples" if r["no_grasp_reason"] is None
                else f"no grasp: {r['no_grasp_reason']}")
        if r.get("n_combinations"):
            rate = r["success_rate"]
            what += (f", {r['n_combinations']} validated, {r['n_success']} success "
                     f"({100 * (rate or 0):.1f} %)")
        if "best_grasp" in r:
            what += ("; no grasp to send" if r["best_grasp"] is None else
                     f"; {'NOT robust' if r['robust'] is False else 'send'} grasp "
                     f"{r['best_grasp']} ({robust_text(r['robust'], r['best_p_lower'])})")
        lines.append(f"  {r['dir']}{copy}: {what}")
    return lines
