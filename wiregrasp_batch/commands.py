"""The commands of the command line, one function each (``cmd_plan``, ``cmd_run``,
``cmd_validate``, ``cmd_bench``, ``cmd_sweep``, ``cmd_replay``, ``cmd_report``). ``cli``
parses the options and calls them (:func:`run_command` makes the Config of those that plan or
lift); each returns its exit status and prints its results. Bad input raises
:class:`~wiregrasp_batch.errors.InputError` or :class:`~wiregrasp_batch.errors.ParamError`,
which ``cli`` turns into one line.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time

import mujoco
import numpy as np

from wiregrasp_batch import bench, pipeline
from wiregrasp_batch.display import ProgressDisplay
from wiregrasp_batch.errors import InputError, ParamError
from wiregrasp_batch.files import as_text, make_dir
from wiregrasp_batch.options import config_from_args, params_from_args
from wiregrasp_batch.params import Config, PlanParams, SceneParams, check_range
from wiregrasp_batch.physics.drive import check_lift_is_judgeable
from wiregrasp_batch.planning.hooks import hook_geometry
from wiregrasp_batch.planning.loading import check_regular_file, read_grasps
from wiregrasp_batch.planning.part import UNIT_TO_M, detect_units
from wiregrasp_batch.planning.placements import placement_notes
from wiregrasp_batch.reporting import outcome, text
from wiregrasp_batch.reporting.answer import choose_best
from wiregrasp_batch.reporting.exports import export_grasp, export_poses
from wiregrasp_batch.reporting.replay import gl_available, render_grasp, replay
from wiregrasp_batch.reporting.results import (
    body_row,
    write_bodies,
    write_plan,
    write_validation,
)
from wiregrasp_batch.sweep.driver import run_sweep
from wiregrasp_batch.sweep.pool import check_ray_address
from wiregrasp_batch.sweep.report import write_report

log = logging.getLogger("wiregrasp_batch")

NO_GRASP_EXIT = 3
"""Exit status of ``run`` and ``validate`` when the part (or a body of the file) has no grasp
to send: no valid quadruple, or no grasp that succeeded in the nominal lift. The results are
written; the status tells a script not to send anything."""

NOT_ROBUST_EXIT = 4
"""Exit status of ``run`` and ``validate`` when the part (or every body of the file) has a
grasp, but one (of a body, at least) did not reach the robust level in its trials: it lifted
in the nominal lift and in some trials, and a cell should not send it unattended. The results
and best_grasp.json (``robust: false``) are written; the summary's last line says what to try.
A grasp not ranked (``--trials 0``, the user's choice) is not counted here."""


def exit_status(answers) -> int:
    """The exit status of ``run`` or ``validate`` from each part's answer (``answers``: dicts
    with ``grasp`` (None: no grasp to send) and ``robust`` (True, False, or None: not
    ranked)): 0, :data:`NO_GRASP_EXIT` where any has no grasp, else :data:`NOT_ROBUST_EXIT`
    where any is not robust."""
    if any(a["grasp"] is None for a in answers):
        return NO_GRASP_EXIT
    if any(a["robust"] is False for a in answers):
        return NOT_ROBUST_EXIT
    return 0


LIFTING = ("run", "validate", "sweep")
"""The commands that lift grasps: their Config is checked to judge a grasp before any work."""


def command_config(a) -> Config | None:
    """The Config of a parsed command that plans (``plan``: its planning options) or lifts
    (every option; the lift checked long enough to tell the verdicts apart); None for the
    others."""
    if a.command == "plan":
        return Config(plan=params_from_args(PlanParams, a))
    if a.command not in LIFTING:
        return None
    config = config_from_args(a)  # the options checked before any file is read
    if a.command == "validate":
        a.given = read_grasps(a.grasps)
        a.units, a.orientation = given_placement(a, a.given)
        if a.bed is None:  # the bed the grasps were validated in, else the default
            a.bed = a.given.bed or SceneParams().bed
        config = config_from_args(a)
    check_lift_is_judgeable(config)
    return config


def given_placement(a, given) -> tuple:
    """``validate``'s (units, orientation): those of the grasp file's placement, where it has
    one and the options are not given, else the options' (their defaults where not given).

    Raises
    ------
    InputError
        ``--units`` or ``--orientation`` given, and other than the grasp file's placement.
    """
    place = given.placement
    chosen = []
    for name, default in (("units", PlanParams().units), ("orientation",
                                                          PlanParams().orientation)):
        option = getattr(a, name)
        if place is None:
            chosen.append(default if option is None else option)
        elif option is None or option == place[name]:
            chosen.append(place[name])
        else:
            raise InputError(a.grasps, f"its grasps were made with --{name} {place[name]}, "
                                       f"not --{name} {option}: leave --{name} out (the file's "
                                       f"placement is taken) or plan the part again")
    return tuple(chosen)


def run_command(a, on_mujoco_warning=None) -> int:
    """Run the parsed command ``a.command`` (``cmd_<name>``, with its Config where it has
    one); returns its exit status. ``on_mujoco_warning(text)``: told MuJoCo C's warnings
    meanwhile, instead of MuJoCo printing them."""
    command = globals()[f"cmd_{a.command}"]
    old = mujoco.get_mju_user_warning()
    if on_mujoco_warning is not None:
        mujoco.set_mju_user_warning(on_mujoco_warning)
    try:
        config = command_config(a)
        return command(a) if config is None else command(a, config)
    finally:
        mujoco.set_mju_user_warning(old)


def shown(path) -> str:
    """A path as printable text: bytes that are not UTF-8 appear as ``\\xNN``."""
    return as_text(os.fspath(path))


def _print(lines) -> None:
    for line in lines:
        print(line)


def check_out_dir(out: str) -> None:
    """Prove the ``--out`` folder writable before any work, creating nothing: the folder, or
    the nearest folder above it that exists, takes a temporary file.

    Raises
    ------
    InputError
        ``out`` is an existing file, or the folder cannot be made or written.
    """
    if os.path.lexists(out) and not os.path.isdir(out):
        raise InputError(out, "--out is an existing file, not a folder")
    base = os.path.abspath(out)
    while not os.path.lexists(base):
        base = os.path.dirname(base)
    if not os.path.isdir(base):
        raise InputError(out, f"--out cannot be written ({base} is not a folder)")
    try:
        with tempfile.TemporaryFile(dir=base):
            pass
    except OSError as e:
        raise InputError(out, f"--out cannot be written ({e.strerror})") from None


# ---- a file's bodies ----


def _out_dir(a, body) -> str:
    """A part's output folder: OUT itself for the whole file, OUT/body_K for a body (made,
    refusing a link planted there: ``files.make_dir``)."""
    return a.out if body.index is None else make_dir(os.path.join(a.out, body.name), a.out)


def _label(a, body) -> str:
    name = shown(os.path.basename(a.part))
    return name if body.index is None else f"{name} {body.name}"


def _each_body(a, bodies, first, copy) -> list:
    """Each body of the file into its folder: ``first(body, out)`` for a body of its own,
    returning (its bodies.json row, what a copy of it needs), and ``copy(body, out, that)`` for
    a copy of an earlier body, returning its row. Returns the rows."""
    rows, firsts = [], {}
    for body in bodies:
        out = _out_dir(a, body)
        if body.copy_of is None:
            row, firsts[body.index] = first(body, out)
        else:
            row = copy(body, out, firsts[body.copy_of])
        rows.append(row)
    return rows


def _print_units(config: Config, bodies) -> None:
    """Print the units chosen by ``--units auto`` (from the whole file's extents)."""
    if config.plan.units != "auto":
        return
    ext = np.ptp(np.concatenate([b.triangles.reshape(-1, 3) for b in bodies]), axis=0)
    unit = bodies[0].units if bodies[0].units != "auto" else detect_units(ext)
    print(text.units_line(unit, ext, UNIT_TO_M[unit]))


def _warn_not_watertight(plan, body) -> None:
    if not plan.part.watertight:
        what = f"{body.name}: mesh" if body.index is not None else "mesh"
        log.warning("%s is not watertight: centroid from the silhouette's area, not the "
                    "centre of mass", what)


def _check_exports(a, body, plan) -> None:
    n_quads = len(plan.quadruples)
    for k in a.export_grasp:
        if k != "best" and body.index is None and not 0 <= k < n_quads:
            raise InputError(a.part, f"--export-grasp {k}: the plan has {n_quads} quadruples "
                                     f"(valid: 0..{n_quads - 1})" if n_quads else
                             f"--export-grasp {k}: the plan has no quadruples")


def _finish_bodies(a, config: Config, bodies, rows) -> None:
    """With several bodies: OUT/bodies.json and one printed line per body."""
    if len(bodies) < 2:
        return
    write_bodies(a.out, a.part, bodies[0].file_sha256, rows, config.to_dict())
    _print(text.bodies_lines(shown(os.path.basename(a.part)), rows,
                             sum(b.copy_of is not None for b in bodies)))
    print(f"wrote {shown(os.path.join(a.out, 'bodies.json'))} and a folder per body")
    weak = [r for r in rows if r.get("robust") is False]
    if weak:
        print(text.bodies_advice(weak, config.plan.orientation))


# ---- plan ----


def cmd_plan(a, config: Config) -> int:
    """Plan every body of the file (a copy: its first's plan, moved) into OUT."""
    if "best" in a.export_grasp:
        raise InputError(a.part, "--export-grasp best: the best grasp comes from the trials' "
                                 "ranking, which plan does not run (run PART --export-grasp "
                                 "best ranks and exports it)")
    check_out_dir(a.out)
    bodies = pipeline.split_bodies(a.part, config)
    _print_units(config, bodies)

    def first(body, out):
        t0 = time.perf_counter()
        p = pipeline.plan_body(body, config)
        _warn_not_watertight(p, body)
        return _write_plan(a, config, body, out, p, t0), (p, out)

    def copy(body, out, first):
        t0 = time.perf_counter()
        return _write_plan(a, config, body, out, pipeline.move_plan_to(first[0], body), t0,
                           figures_from=first[1])

    _finish_bodies(a, config, bodies, _each_body(a, bodies, first, copy))
    return 0


def _write_plan(a, config: Config, body, out: str, p, t0: float, figures_from=None) -> dict:
    """plan's outputs of one body (its plan ``p``, made since ``t0``): plan.json,
    candidates.png, the exported grasps and the printed line. Returns its bodies.json row."""
    _check_exports(a, body, p)
    p.timings_s["total"] = time.perf_counter() - t0 + body.read_s
    write_plan(out, p, a.part, body.file_sha256, config.to_dict(), body, figures_from)
    n_quads = len(p.quadruples)
    for k in a.export_grasp:  # the whole file must have quadruple K; a body is noted
        if 0 <= k < n_quads:
            export_grasp(out, p, k, config.scene, a.part, body.file_sha256, body)
        elif body.index is not None:
            print(f"  note: {body.name} has {n_quads} quadruples: no grasp_{k}")
    print(text.plan_line(_label(a, body), p, body.copy_of))
    print(f"wrote {shown(os.path.join(out, 'plan.json'))} and candidates.png")
    return body_row(body, p)


# ---- run and validate ----


def cmd_run(a, config: Config) -> int:
    """Plan, validate, rank and write every body of the file (a copy: its first's results,
    moved); then the videos."""
    check_out_dir(a.out)
    if a.video:
        _check_video()
    display = ProgressDisplay(a.quiet)
    bodies = pipeline.split_bodies(a.part, config)
    _print_units(config, bodies)
    lifts = []  # each body's (Prepared, results.json, folder): its video's lift

    def first(body, out):
        t0 = time.perf_counter()
        display.prefix = "" if body.index is None else f"{body.name}: "

        prep = pipeline.planned(a.part, config, body)
        _warn_not_watertight(prep.plan, body)
        _check_exports(a, body, prep.plan)
        write_plan(out, prep.plan, a.part, body.file_sha256, config.to_dict(), body)
        prep = pipeline.make_ready(prep, config, cache_dir=a.cache_dir, progress=display)
        result = outcome.validate_and_write(prep, config, out, a.part, t0,
                                            cache_dir=a.cache_dir, progress=display)
        display.close()  # the ranking's bar ends before anything is printed
        if len(bodies) == 1:
            _print(text.validation_lines(_label(a, body), result.doc, out))
        lifts.append((prep, result.doc, out))
        return _run_row(a, config, body, prep, result, out), (prep, result, out)

    def copy(body, out, first):
        display.prefix = f"{body.name}: "
        prep, result = _write_copy(a, config, body, first, out)
        lifts.append((prep, result.doc, out))
        return _run_row(a, config, body, prep, result, out)

    try:
        rows = _each_body(a, bodies, first, copy)
    finally:
        display.close()
    _finish_bodies(a, config, bodies, rows)
    if a.video:
        for prep, doc, out in lifts:
            _write_video(prep, doc, out)
    return exit_status([{"grasp": r["best_grasp"], "robust": r["robust"]} for r in rows])


def _run_row(a, config: Config, body, prep, result, out: str) -> dict:
    """run's --export-grasp of one body, and its bodies.json row with its validation."""
    _export_run(a, config, prep, result, out)
    best = result.best
    return {**body_row(body, prep.plan),
            **{k: result.summary[k] for k in ("n_combinations", "n_success", "success_rate")},
            "best_grasp": None if best is None else best["grasp"],
            "best_p_lower": None if best is None else best["p_lower"],
            "robust": None if best is None else best["robust"]}


def _write_copy(a, config: Config, body, first, out: str):
    """run's outputs for a copy of an earlier body: the first's plan, validation and ranking
    (``first``: its Prepared, Outcome and folder) moved onto it; its ``best`` and
    best_grasp.json hold the copy's hooks. Returns (Prepared, Outcome) of the copy."""
    fprep, fresult, fout = first
    p = pipeline.move_plan_to(fprep.plan, body)
    _check_exports(a, body, p)
    write_plan(out, p, a.part, body.file_sha256, config.to_dict(), body, fout)
    prep = pipeline.move_prepared(fprep, body, p)
    fval = fresult.validation
    val = None if fval is None else pipeline.move_validation(fval, p.moved_by)
    summary = {**fresult.summary, "notes": [*fresult.summary["notes"],
                                            f"a copy of body_{body.copy_of}: its validation, "
                                            f"moved"]}
    doc = write_validation(out, val, summary, config, prep, a.part, body.file_sha256, body,
                           fresult.ranking, moved_by=p.moved_by,
                           figures_from=None if val is None else fout)
    return prep, outcome.Outcome(doc=doc, validation=val, ranking=fresult.ranking)


def _export_run(a, config: Config, prep, result, out: str) -> None:
    """run's --export-grasp into ``out``: quadruples of the plan by their number, and the grasp
    to send ('best'); a part or body without it is noted."""
    n_quads = len(prep.plan.quadruples)
    val = result.validation
    body = prep.body
    source = {"part_path": a.part, "sha256": result.doc["sha256"], "body": body}
    rows = {c["grasp"]: c for c in result.doc["combinations"]}
    level = config.trials.robust_p_lower
    for k in a.export_grasp:
        best = (None if val is None or k != "best"
                else choose_best(val, result.ranking, config.sim))
        if best is not None:
            n = int(prep.ids[best])
            paths = export_poses(out, prep.part, config.plan, config.scene, prep.poses,
                                 best, "best", n, scores=rows.get(n), robust_p_lower=level,
                                 bed=config.scene.bed, **source)
        elif k != "best" and 0 <= k < n_quads:
            g = np.flatnonzero(prep.ids == k)  # a quadruple validated: its trials too
            if len(g):
                paths = export_poses(out, prep.part, config.plan, config.scene, prep.poses,
                                     int(g[0]), str(k), k, scores=rows.get(k),
                                     robust_p_lower=level, bed=config.scene.bed, **source)
            else:
                paths = export_grasp(out, prep.plan, k, config.scene, **source)
        elif k == "best":
            why = (result.doc.get("no_best") or {}).get("reason", "no grasp")
            print(f"  note: no grasp to export as grasp_best ({why})")
            continue
        else:
            print(f"  note: no grasp to export as grasp_{k} ({n_quads} quadruples)")
            continue
        print(f"wrote {paths[0]}, {os.path.basename(paths[1])} and "
              f"{os.path.basename(paths[2])}")


def _check_given_placement(a, given, part, sha256: str) -> list:
    """The grasp file's placement against the part as laid here: a rotation other than the
    file's is refused (its hooks' coordinates would mean other places); other content than
    the file was made for is a note. Returns the notes."""
    place = given.placement
    if place is None:
        return []
    turn = np.asarray(part.transform, np.float64)[:3, :3].T @ np.asarray(place["rotation"])
    angle = float(np.degrees(np.arccos(np.clip(0.5 * (np.trace(turn) - 1.0), -1.0, 1.0))))
    if angle > 1e-3:
        raise InputError(a.grasps, f"its placement ({place['orientation']}) lays the part "
                                   f"{angle:.3g} deg otherwise than {shown(a.part)} lies here: "
                                   f"the grasps were made for another part")
    made_for = (given.part or {}).get("sha256")
    if made_for and made_for != sha256:
        return [f"the grasps were made for a file of sha256 {made_for[:12]}..., "
                f"{shown(os.path.basename(a.part))} is {sha256[:12]}..."]
    return []


def cmd_validate(a, config: Config) -> int:
    """Lift the grasps of GRASPS.json on the whole file, rank every one, write the results."""
    check_out_dir(a.out)
    given = getattr(a, "given", None) or read_grasps(a.grasps)
    placements = given.placements
    t0 = time.perf_counter()
    whole = pipeline.whole_part(a.part, config)  # checked before any decomposition
    notes = _check_given_placement(a, given, pipeline.body_part(whole, config),
                                   whole.file_sha256)
    display = ProgressDisplay(a.quiet)
    try:
        prep = pipeline.prepare(a.part, config, placements=placements, cache_dir=a.cache_dir,
                                progress=display, grasp_ids=given.ids)
        tip = hook_geometry(config.plan, config.scene,
                            float(prep.part.bounds_m[0, 2])).tip_length_m
        notes += placement_notes(prep.part.vertices[prep.part.faces][:, :, :2], placements[0],
                                 tip)
        for n in notes:
            log.warning("%s", n)
        result = outcome.validate_and_write(prep, config, a.out, a.part, t0,
                                            cache_dir=a.cache_dir, progress=display,
                                            every=True, notes=notes)
        display.close()
        _print(text.validation_lines(shown(os.path.basename(a.part)), result.doc, a.out))
    finally:
        display.close()
    best = result.best or {"grasp": None, "robust": None}
    return exit_status([best])


def _check_video() -> None:
    """--video needs offscreen OpenGL: checked before any work."""
    why = gl_available()
    if why is not None:
        raise ParamError(f"--video: {why}")


def _write_video(prep, doc: dict, out: str) -> None:
    """The shown grasp of a body's results.json ``doc`` lifted on the part and pieces it was
    validated with (``prep``: a copy's are its first's, moved) into ``out``/lift_grasp_N.mp4."""
    if prep.pieces is None:  # nothing validated
        return
    try:
        r = render_grasp(prep.part, prep.pieces, doc, out)
    except ValueError:  # no combination: nothing to show
        return
    print(f"wrote {shown(r['path'])} (grasp {r['grasp']}, {r['verdict']}, {r['frames']} frames)")


# ---- the others ----


def cmd_replay(a) -> int:
    """Render one grasp's lift of a run's output folder."""
    if a.grasp is not None:
        check_range("--grasp", a.grasp, 0, 1 << 31)
    if a.seconds is not None:
        check_range("--seconds", a.seconds, 0.001, 1000.0)
    check_range("--fps", a.fps, 1.0, 240.0)
    if not os.path.lexists(os.path.join(a.dir, "results.json")):  # anything else: said by
        raise InputError(a.dir, "no results.json here (a run or validate --out folder)")
    _check_video()
    try:
        r = replay(a.dir, a.grasp, a.out, a.seconds, a.fps, a.cache_dir, a.pieces)
    except ValueError as e:
        raise InputError(os.path.join(a.dir, "results.json"), str(e)) from None
    print(f"wrote {shown(r['path'])}: grasp {r['grasp']} ({r['verdict']}), {r['frames']} frames "
          f"of {r['seconds']:.2f} s at {r['fps']:g} fps")
    return 0


def cmd_bench(a) -> int:
    """Measure and write bench.json and bench.md; print bench.md."""
    parts = a.parts or [bench.default_part()]
    for p in parts:
        check_regular_file(p)  # a folder, a device: said as what it is, before any work
    check_out_dir(a.out)
    options = bench.BenchOptions(
        sizes=None if a.sizes is None else tuple(a.sizes), nstep=a.nstep,
        mujoco_nstep=a.mujoco_nstep, lift_s=a.lift_s, e2e_combinations=a.e2e_combinations,
        rank_top=a.rank_top, trials=a.trials, rank_combinations=a.rank_combinations,
        rule_combinations=a.rule_combinations, mujoco_combinations=a.mujoco_combinations,
        backend=a.backend)
    doc = bench.run_bench(parts, a.out, options, a.cache_dir)
    print(bench.to_markdown(doc))
    print(f"wrote {os.path.join(a.out, 'bench.json')} and bench.md")
    return 0


def cmd_sweep(a, config: Config) -> int:
    """Sweep the inputs into OUT/results.sqlite; print a line per part computed."""
    if a.workers is not None:
        check_range("--workers", a.workers, 1, 256)
    if a.ahead is not None:
        check_range("--ahead", a.ahead, 0, 256)
    if a.ray is not None:
        check_ray_address(a.ray)  # before OUT is made: Ray would wait minutes
    check_out_dir(a.out)
    display = ProgressDisplay(a.quiet)
    try:
        res = run_sweep(a.inputs, a.out, config, a.cache_dir, a.workers, a.retry_errors, a.ray,
                        progress=display, wait=a.wait, ahead=a.ahead)
    except FileNotFoundError as e:
        raise InputError(str(e), "no such file or folder") from None
    finally:
        display.close()
    if res.files == 0:
        raise InputError(" ".join(a.inputs), "no STL files found")
    _print(res.lines(os.path.join(a.out, "results.sqlite")))
    return 1 if res.failed or res.skipped_errors else 0


def cmd_report(a) -> int:
    """The HTML report and CSVs of a sweep folder."""
    if not os.path.isfile(os.path.join(a.out, "results.sqlite")):
        raise InputError(a.out, "no results.sqlite here (run a sweep into it first)")
    r = write_report(a.out)
    print(f"wrote {r['index']} ({r['parts']} parts, {r['combinations']} combinations)")
    return 0
