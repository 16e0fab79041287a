"""Command-line interface: ``python -m wiregrasp_batch {plan,run,validate,...}``.

Bad input or bad parameters print one line, ``error: <file>: <what is wrong>``, and exit 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import signal
import sys
import time

from wiregrasp_batch.errors import InputError, OutputError, ParamError, SimulationError
from wiregrasp_batch.params import (
    Config,
    PlanParams,
    SceneParams,
    SimParams,
    TrialParams,
    flag_of,
)
from wiregrasp_batch.physics.decompose import DecompositionError
from wiregrasp_batch.versions import version_line

log = logging.getLogger("wiregrasp_batch")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2."""

    def error(self, message):
        sys.stderr.write(f"error: {self.prog}: {message}\n")
        sys.exit(2)


_TYPES = {"int": int, "float": float, "str": str, "bool": bool}


def add_param_options(parser, cls, title: str, given_grasps: bool = False) -> None:
    """Add one option per field of the parameter dataclass ``cls`` (flag, type, choices, help
    and default from the field and its :func:`params.option` metadata). ``given_grasps``: only
    the fields that ``validate`` (given placements, no planning) uses."""
    g = parser.add_argument_group(title)
    for f in dataclasses.fields(cls):
        md = f.metadata
        if given_grasps and not md.get("validate", True):
            continue
        kind = _TYPES[str(f.type).split("|")[0].strip()]
        help_text = md["help"]
        if kind is bool:
            action = "store_false" if f.default else "store_true"
            g.add_argument(flag_of(cls, f.name), dest=f.name, action=action, help=help_text)
            continue
        if f.default is not None:
            help_text += f" (default: {f.default})"
        flag = flag_of(cls, f.name)
        g.add_argument(flag, dest=f.name, type=kind, default=f.default, choices=md.get("choices"),
                       metavar=None if md.get("choices") else flag[2:].upper().replace("-", "_"),
                       help=help_text)


def params_from_args(cls, a):
    """An instance of ``cls`` from the parsed options (fields without an option: defaults)."""
    return cls(**{f.name: getattr(a, f.name) for f in dataclasses.fields(cls)
                  if hasattr(a, f.name)})


def config_from_args(a) -> Config:
    """The Config of parsed ``plan``/``run``/``validate``/``sweep`` options."""
    return Config(plan=params_from_args(PlanParams, a), scene=params_from_args(SceneParams, a),
                  sim=params_from_args(SimParams, a), trials=params_from_args(TrialParams, a))


def _add_physics_options(p, given_grasps: bool = False) -> None:
    add_param_options(p, SceneParams, "physics scene")
    p.add_argument("--cache-dir", default=None,
                   help="decomposition cache (default $WIREGRASP_CACHE_DIR or "
                        "~/.cache/wiregrasp_batch)")
    add_param_options(p, SimParams, "lift and verdicts")
    add_param_options(p, TrialParams, "ranking: perturbed trials of the grasps", given_grasps)


def _export_arg(value: str):
    """--export-grasp's value: a quadruple index, or 'best'."""
    if value == "best":
        return value
    try:
        k = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a quadruple index or 'best', got {value!r}"
                                         ) from None
    if k < 0:
        raise argparse.ArgumentTypeError(f"must be a quadruple index (0 or more) or 'best', "
                                         f"got {value!r}")
    return k


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="wiregrasp_batch",
                description="Find and prove grasps for four-wire grippers from STL files.")
    p.add_argument("--version", action="version", version=version_line(),
                   help="the tool's version and the MuJoCo, mujoco_warp and Warp it runs on")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    p.add_argument("--verbose", action="store_true", help="also print the library's info lines")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    pl = sub.add_parser("plan", help="candidate points and every valid quadruple of a part",
                        description="Plan grasps: silhouette, offset contour, candidate points, "
                                    "valid quadruples. Writes plan.json and candidates.png; "
                                    "a file of several bodies gets a folder per body.")
    pl.add_argument("part", help="STL file (binary or ASCII)")
    pl.add_argument("--out", required=True, help="output folder (with several bodies: "
                                                   "OUT/bodies.json and OUT/body_K/)")
    pl.add_argument("--export-grasp", type=_export_arg, action="append", default=[],
                    metavar="K", help="also write quadruple K (the grasp's number) merged "
                                      "with its hooks as GLB and STL, and its hooks as "
                                      "grasp_K.json, validate --grasps input (repeatable); the "
                                      "best grasp comes from the trials' ranking, which plan "
                                      "does not run: use run PART --export-grasp best")
    add_param_options(pl, PlanParams, "planning")
    pl.set_defaults(func=cmd_plan)

    rn = sub.add_parser("run", help="plan a part, then validate every quadruple in physics",
                        description="Plan, then lift every valid quadruple in one batched "
                                    "simulation and race the successes through perturbed "
                                    "trials. Writes plan.json, candidates.png, results.json, "
                                    "combinations.csv, scene.xml, and best_grasp.png and "
                                    "best_grasp.json (the grasp to send) or failures.png (none "
                                    "succeeded). Exit status 3: no grasp to send.")
    rn.add_argument("part", help="STL file (binary or ASCII)")
    rn.add_argument("--out", required=True, help="output folder (with several bodies: "
                                                   "OUT/bodies.json and OUT/body_K/)")
    rn.add_argument("--quiet", action="store_true",
                    help="no progress display (there is none either when stderr is not a "
                         "terminal)")
    rn.add_argument("--export-grasp", type=_export_arg, action="append", default=[],
                    metavar="K|best", help="also write quadruple K of the plan (the grasp's "
                                           "number), or the grasp to send (the best-ranked "
                                           "nominal success), merged with its hooks as GLB and "
                                           "STL, and its hooks as grasp_K.json (repeatable)")
    rn.add_argument("--video", action="store_true",
                    help="also render the shown grasp's lift into lift_grasp_N.mp4 (needs "
                         "offscreen OpenGL: EGL or OSMesa, see replay)")
    add_param_options(rn, PlanParams, "planning")
    _add_physics_options(rn)
    rn.set_defaults(func=cmd_run)

    va = sub.add_parser("validate", help="validate given hook placements on a part",
                        description="Lift given grasps. GRASPS.json: a list of grasps, each a "
                                    "list of four {x_m, y_m, dir: [dx, dy]} in the part frame of "
                                    "plan.json (best_grasp.json is one); a grasp's number is "
                                    "its index in the file. Exit status 3: no grasp succeeded.")
    va.add_argument("part", help="STL file")
    va.add_argument("--grasps", required=True, help="GRASPS.json")
    va.add_argument("--out", required=True, help="output folder")
    va.add_argument("--quiet", action="store_true", help="no progress display")
    add_param_options(va, PlanParams, "part and wire", given_grasps=True)
    _add_physics_options(va, given_grasps=True)
    va.set_defaults(func=cmd_validate)

    be = sub.add_parser("bench", help="throughput benchmark: Warp vs MuJoCo C, end to end",
                        description="Measure simulation throughput (world-steps/s) of the Warp "
                                    "backend and of MuJoCo C on the same worlds, a part's "
                                    "end-to-end validation and planning. Writes bench.json and "
                                    "bench.md.")
    be.add_argument("--parts", nargs="+", default=None,
                    help="STL files (default: angle_block, shipped with the package)")
    be.add_argument("--out", default="bench_out")
    be.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="nworld sizes (default: 256 to 65536 on a GPU, as memory allows; "
                         "16 64 256 on a CPU)")
    be.add_argument("--nstep", type=int, default=1001, help="Warp steps per size")
    be.add_argument("--mujoco-nstep", type=int, default=200, help="MuJoCo C steps per size")
    be.add_argument("--lift-s", type=float, default=10.0, help="end-to-end simulated seconds")
    be.add_argument("--e2e-combinations", type=int, default=300,
                    help="quadruples of the first part's end to end (0: no end to end)")
    be.add_argument("--rank-top", type=int, default=0,
                    help="a ranking row on the first part: rank its N best nominal successes "
                         "on Warp and on MuJoCo C, side by side (default 0: none)")
    be.add_argument("--trials", type=int, default=8, help="trials per ranked grasp (default 8)")
    be.add_argument("--rank-combinations", type=int, default=None,
                    help="quadruples validated nominally to find those successes (a seeded "
                         "subset; default 4 x --rank-top, 0: all)")
    be.add_argument("--rule-combinations", type=int, default=None,
                    help="grasps of every part's end to end with and without the early success "
                         "rule (--full-lift) side by side (default: every valid quadruple on a "
                         "GPU, 256 on a CPU; 0: none)")
    be.add_argument("--mujoco-combinations", type=int, default=2048,
                    help="on a GPU, of those grasps the seeded subset also run on MuJoCo C with "
                         "the early rule (0: none)")
    be.add_argument("--backend", choices=("auto", "cuda", "cpu", "mujoco"), default="auto",
                    help="the Warp side of the throughput and end-to-end rows (auto: CUDA "
                         "where present, else Warp CPU; mujoco: Warp CPU there, MuJoCo C for "
                         "the rules rows); the rules rows run as `run --backend` would")
    be.add_argument("--cache-dir", default=None)
    be.set_defaults(func=cmd_bench)

    sw = sub.add_parser("sweep", help="run many STL files, resumable, into results.sqlite",
                        description="Plan and validate every STL file under the given folders "
                                    "or globs into OUT/results.sqlite. Rerunning skips parts "
                                    "already done with the same parameters.")
    sw.add_argument("inputs", nargs="+", metavar="DIR_OR_GLOB")
    sw.add_argument("--out", required=True)
    sw.add_argument("--retry-errors", action="store_true", help="retry parts that failed")
    sw.add_argument("--workers", type=int, default=None,
                    help="CPU workers planning/decomposing ahead (default: cores - 1)")
    sw.add_argument("--ray", default=None, metavar="auto|ADDRESS",
                    help="run each part as a Ray task (one GPU each where GPUs exist)")
    sw.add_argument("--quiet", action="store_true",
                    help="no progress display (none either when stderr is not a terminal; "
                         "--verbose logs a line per part)")
    sw.add_argument("--wait", action="store_true",
                    help="if another sweep is writing into OUT, wait for it (default: refuse)")
    add_param_options(sw, PlanParams, "planning")
    _add_physics_options(sw)
    sw.set_defaults(func=cmd_sweep)

    rl = sub.add_parser("replay", help="render a grasp's lift from a run's output as a video",
                        description="Lift one grasp of a run or validate output folder again "
                                    "(its results.json: the part, the parameters, the hooks) "
                                    "and render it offscreen into an MP4, the camera following "
                                    "the part, the failure marked. Needs offscreen OpenGL: EGL "
                                    "(MUJOCO_GL=egl, the default) or OSMesa (MUJOCO_GL=osmesa).")
    rl.add_argument("dir", metavar="DIR", help="a run or validate --out folder (or its body_K)")
    rl.add_argument("--grasp", type=int, default=None,
                    help="the grasp's number (default: the grasp to send, else the first)")
    rl.add_argument("--out", default=None, help="the video (default DIR/lift_grasp_N.mp4)")
    rl.add_argument("--seconds", type=float, default=None,
                    help="simulated seconds to show (default: until 1 s after the grasp's "
                         "decision)")
    rl.add_argument("--fps", type=float, default=30.0, help="frames per simulated second")
    rl.add_argument("--cache-dir", default=None, help="decomposition cache")
    rl.set_defaults(func=cmd_replay)

    rp = sub.add_parser("report", help="HTML report and CSVs of a sweep",
                        description="Write OUT/report/index.html, parts.csv, combinations.csv.")
    rp.add_argument("out", metavar="OUT")
    rp.set_defaults(func=cmd_report)
    return p


class _OneLineLog(logging.Handler):
    """The library's log records as one line each on stderr: ``warning: <file>: <message>``."""

    def __init__(self, path, level):
        super().__init__(level)
        self.path = path

    def emit(self, record):
        sys.stderr.write(f"{record.levelname.lower()}: {self.path}: {record.getMessage()}\n")


def shown(path) -> str:
    """A path as printable text: bytes that are not UTF-8 appear as ``\\xNN``."""
    from wiregrasp_batch.files import as_text

    return as_text(os.fspath(path))


def check_out_dir(out: str) -> None:
    """Prove the ``--out`` folder writable before any work, creating nothing: the folder, or
    the nearest folder above it that exists, takes a temporary file.

    Raises
    ------
    InputError
        ``out`` is an existing file, or the folder cannot be made or written.
    """
    import tempfile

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


def _report_units(config, bodies) -> None:
    """Print the units chosen by ``--units auto`` (from the whole file's extents)."""
    if config.plan.units != "auto":
        return
    import numpy as np

    from wiregrasp_batch.planning.part import detect_units

    pts = np.concatenate([b.triangles.reshape(-1, 3) for b in bodies])
    ext = np.ptp(pts, axis=0)
    unit = bodies[0].units if bodies[0].units != "auto" else detect_units(ext)
    print(f"units: auto -> {unit} (extents {ext[0]:.4g} x {ext[1]:.4g} x {ext[2]:.4g} in file "
          f"units)")


def _report_plan(plan, body) -> None:
    """Warn about a mesh that is not watertight."""
    if not plan.part.watertight:
        what = f"{body.name}: mesh" if body.index is not None else "mesh"
        log.warning("%s is not watertight: centroid from the silhouette's area, not the "
                    "centre of mass", what)


def _out_dir(a, body) -> str:
    """A part's output folder: OUT itself for the whole file, OUT/body_K for a body (made,
    refusing a link planted there: ``files.make_dir``)."""
    from wiregrasp_batch.files import make_dir

    return a.out if body.index is None else make_dir(os.path.join(a.out, body.name), a.out)


def _label(a, body) -> str:
    name = shown(os.path.basename(a.part))
    return name if body.index is None else f"{name} {body.name}"


def _quads_text(plan) -> str:
    n, n_valid = len(plan.quadruples), plan.n_valid_quadruples or len(plan.quadruples)
    if n_valid > n:
        return f"{n_valid} valid quadruples ({n} kept: --max-quadruples)"
    return f"{n} valid quadruples"


def _plan_line(a, body, plan) -> str:
    c = plan.candidates.counts()
    if plan.moved_by is not None:
        return (f"{_label(a, body)}: copy of body_{body.copy_of} ({_moved_text(plan.moved_by)}):"
                f" its plan moved, {_quads_text(plan)}")
    line = (f"{_label(a, body)}: {len(plan.candidates.xy_m)} points ({c['concave']} concave, "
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


def _moved_text(m) -> str:
    """A copy's motion for a person: offset in mm, and the turn where there is one."""
    off = ", ".join(f"{1e3 * v:.4g}" for v in m.offset_m)
    turn = m.to_dict()["rotation_deg"]
    return f"moved ({off}) mm" + (f", turned {turn:.4g} deg" if turn else "")


def _body_row(body, plan) -> dict:
    """bodies.json's row of one body (validation counts are added by ``run``)."""
    from wiregrasp_batch.reporting.results import shells_to_dict

    lo = body.triangles.reshape(-1, 3).min(axis=0) * plan.part.scale_to_m
    hi = body.triangles.reshape(-1, 3).max(axis=0) * plan.part.scale_to_m
    return {"index": body.index, "dir": body.name, "sha256": body.sha256,
            "copy_of": body.copy_of,
            "moved_by": None if plan.moved_by is None else plan.moved_by.to_dict(),
            "n_triangles": int(len(body.triangles)), "n_shells": body.n_shells,
            **shells_to_dict(body, plan.part.scale_to_m),
            "bounds_m": [lo.tolist(), hi.tolist()],
            "n_candidates": int(plan.candidates.usable.sum()),
            "n_quadruples": int(len(plan.quadruples)),
            "no_grasp_reason": None if plan.no_grasp is None else plan.no_grasp.message}


def _export_grasps(a, config, body, plan) -> None:
    """``--export-grasp K``: the whole file must have quadruple K; a body without it is
    noted and skipped."""
    from wiregrasp_batch.reporting.exports import export_grasp

    n_quads = len(plan.quadruples)
    for k in a.export_grasp:
        if 0 <= k < n_quads:
            export_grasp(_out_dir(a, body), plan, k, config.scene)
        elif body.index is not None:
            print(f"  note: {body.name} has {n_quads} quadruples: no grasp_{k}")


def _check_exports(a, body, plan) -> None:
    n_quads = len(plan.quadruples)
    for k in a.export_grasp:
        if k != "best" and body.index is None and not 0 <= k < n_quads:
            raise InputError(a.part, f"--export-grasp {k}: the plan has {n_quads} quadruples "
                                     f"(valid: 0..{n_quads - 1})" if n_quads else
                             f"--export-grasp {k}: the plan has no quadruples")


def _finish_bodies(a, config, bodies, rows) -> None:
    """With several bodies: OUT/bodies.json and one printed line per body."""
    from wiregrasp_batch.reporting.results import write_bodies

    if len(bodies) < 2:
        return
    write_bodies(a.out, a.part, bodies[0].file_sha256, rows, config.to_dict())
    n_copies = sum(b.copy_of is not None for b in bodies)
    print(f"{shown(os.path.basename(a.part))}: {len(bodies)} bodies"
          + (f", {n_copies} of them copies of another (computed once, moved)" if n_copies
             else ""))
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
                     f"; send grasp {r['best_grasp']}" + (" (robust)" if r["robust"] else ""))
        print(f"  {r['dir']}{copy}: {what}")
    print(f"wrote {shown(os.path.join(a.out, 'bodies.json'))} and a folder per body")


def cmd_plan(a) -> int:
    from wiregrasp_batch.pipeline import move_plan_to, plan_body, split_bodies
    from wiregrasp_batch.reporting.results import write_plan

    config = Config(plan=params_from_args(PlanParams, a))
    if "best" in a.export_grasp:
        raise InputError(a.part, "--export-grasp best: the best grasp comes from the trials' "
                                 "ranking, which plan does not run (run PART --export-grasp "
                                 "best ranks and exports it)")
    check_out_dir(a.out)
    bodies = split_bodies(a.part, config)
    _report_units(config, bodies)
    rows, firsts = [], {}
    for body in bodies:
        t0 = time.perf_counter()
        out = _out_dir(a, body)
        first = None
        if body.copy_of is None:
            plan = plan_body(body, config)
            _report_plan(plan, body)
        else:  # a copy: the first's plan moved
            plan, first = move_plan_to(firsts[body.copy_of][0], body), firsts[body.copy_of][1]
        _check_exports(a, body, plan)
        plan.timings_s["total"] = time.perf_counter() - t0 + body.read_s
        write_plan(out, plan, a.part, body.file_sha256, config.to_dict(), body, first)
        if body.copy_of is None:
            firsts[body.index] = (plan, out)
        _export_grasps(a, config, body, plan)
        print(_plan_line(a, body, plan))
        print(f"wrote {shown(os.path.join(out, 'plan.json'))} and candidates.png")
        rows.append(_body_row(body, plan))
    _finish_bodies(a, config, bodies, rows)
    return 0


def _validate_and_write(a, config, prep, t_start, out=None, progress=None, show=True,
                        every: bool = False, notes=()):
    """Validate ``prep``, rank it (every grasp with ``every``, else its nominal successes) and
    write its results into ``out`` (default ``--out``); a part without grasps gets an empty
    result with its reason; ``notes`` go first into the summary's. Returns (results.json's
    document, Validation or None, Ranking or None)."""
    from wiregrasp_batch.pipeline import rank, validate
    from wiregrasp_batch.reporting import text
    from wiregrasp_batch.reporting.results import (
        FAILURE_PICTURE,
        no_grasp_summary,
        validation_summary,
        write_validation,
    )

    out = out or a.out
    body = prep.body
    sha = prep.sha256 if body is None else body.file_sha256
    label = shown(os.path.basename(a.part)) if body is None else _label(a, body)
    val = ranking = None
    if prep.n_grasps == 0:
        summary = no_grasp_summary(prep, time.perf_counter() - t_start, config,
                                   prep.plan.no_grasp.message)
    else:
        val = validate(prep, config, cache_dir=a.cache_dir, progress=progress)
        ranking = rank(prep, val, config, cache_dir=a.cache_dir, every=every,
                       progress=progress)
        summary = validation_summary(val, prep, time.perf_counter() - t_start, config, ranking)
    summary["notes"] = [*notes, *summary["notes"]]
    doc = write_validation(out, val, summary, config, prep, a.part, sha, body, ranking)
    if show:
        for line in (text.summary_lines(label, summary) + text.ranking_lines(
                summary, doc["ranking"] or []) + text.answer_lines(doc)):
            print(line)
        files = ""
        if val is not None:
            files = (", scene.xml, best_grasp.png, best_grasp.json" if doc["best"] is not None
                     else f", scene.xml, {FAILURE_PICTURE}")
        print(f"wrote {shown(os.path.join(out, 'results.json'))}, combinations.csv{files}")
    return doc, val, ranking


def _export_run(a, config, prep, doc, val, ranking, out) -> None:
    """run's --export-grasp into ``out``: quadruples of the plan by their number, and the grasp
    to send ('best'); a part or body without it is noted."""
    from wiregrasp_batch.reporting.answer import choose_best
    from wiregrasp_batch.reporting.exports import export_grasp, export_poses

    n_quads = len(prep.plan.quadruples)
    for k in a.export_grasp:
        best = None if val is None or k != "best" else choose_best(val, ranking)
        if best is not None:
            paths = export_poses(out, prep.part, config.plan, config.scene, prep.poses,
                                 best, "best", int(prep.ids[best]))
        elif k != "best" and 0 <= k < n_quads:
            paths = export_grasp(out, prep.plan, k, config.scene)
        elif k == "best":
            why = (doc.get("no_best") or {}).get("reason", "no grasp")
            print(f"  note: no grasp to export as grasp_best ({why})")
            continue
        else:
            print(f"  note: no grasp to export as grasp_{k} ({n_quads} quadruples)")
            continue
        print(f"wrote {paths[0]}, {os.path.basename(paths[1])} and "
              f"{os.path.basename(paths[2])}")


NO_GRASP_EXIT = 3
"""Exit status of ``run`` and ``validate`` when the part (or a body of the file) has no grasp
to send: no valid quadruple, or no grasp that succeeded in the nominal lift. The results are
written; the status tells a script not to send anything."""


def cmd_run(a) -> int:
    from wiregrasp_batch.display import ProgressDisplay
    from wiregrasp_batch.physics.validate import check_lift_is_judgeable
    from wiregrasp_batch.pipeline import prepare, split_bodies
    from wiregrasp_batch.reporting.results import write_plan

    config = config_from_args(a)
    check_lift_is_judgeable(config)
    check_out_dir(a.out)
    if a.video:
        _check_video()
    display = ProgressDisplay(a.quiet)
    bodies = split_bodies(a.part, config)
    _report_units(config, bodies)
    rows, firsts = [], {}
    try:
        for body in bodies:
            t0 = time.perf_counter()
            out = _out_dir(a, body)
            display.prefix = "" if body.index is None else f"{body.name}: "
            if body.copy_of is not None:  # a copy: the first's plan and results, moved
                prep, doc, val, ranking = _write_copy(a, config, body, firsts[body.copy_of],
                                                      out)
            else:
                def on_plan(b, plan, out=out):
                    _report_plan(plan, b)
                    _check_exports(a, b, plan)
                    write_plan(out, plan, a.part, b.file_sha256, config.to_dict(), b)

                prep = prepare(a.part, config, cache_dir=a.cache_dir, on_plan=on_plan,
                               body=body, progress=display)
                doc, val, ranking = _validate_and_write(a, config, prep, t0, out, display,
                                                        show=len(bodies) == 1)
                firsts[body.index] = (prep, doc, val, ranking, out)
            _export_run(a, config, prep, doc, val, ranking, out)
            best = doc["best"]
            rows.append({**_body_row(body, prep.plan),
                         **{k: doc["summary"][k] for k in ("n_combinations", "n_success",
                                                           "success_rate")},
                         "best_grasp": None if best is None else best["grasp"],
                         "best_p_lower": None if best is None else best["p_lower"],
                         "robust": None if best is None else best["robust"]})
    finally:
        display.close()
    _finish_bodies(a, config, bodies, rows)
    if a.video:
        for body in bodies:
            _write_video(_out_dir(a, body), a.cache_dir)
    return 0 if all(r["best_grasp"] is not None for r in rows) else NO_GRASP_EXIT


def _check_video() -> None:
    """--video needs offscreen OpenGL: checked before any work."""
    from wiregrasp_batch.reporting.replay import gl_available

    why = gl_available()
    if why is not None:
        raise ParamError(f"--video: {why}")


def _write_video(out: str, cache_dir=None) -> None:
    """The shown grasp of ``out``'s results.json rendered into ``out``/lift_grasp_N.mp4."""
    from wiregrasp_batch.reporting.replay import replay

    if not os.path.isfile(os.path.join(out, "results.json")):
        return
    try:
        r = replay(out, cache_dir=cache_dir)
    except ValueError:  # no combination: nothing to show
        return
    print(f"wrote {shown(r['path'])} (grasp {r['grasp']}, {r['verdict']}, {r['frames']} frames)")


def cmd_replay(a) -> int:
    from wiregrasp_batch.reporting.replay import replay

    if a.grasp is not None:
        _in_range(a.grasp, 0, 1 << 31, "--grasp")
    if a.seconds is not None:
        _in_range(a.seconds, 0.001, 1000.0, "--seconds")
    _in_range(a.fps, 1.0, 240.0, "--fps")
    if not os.path.isfile(os.path.join(a.dir, "results.json")):
        raise InputError(a.dir, "no results.json here (a run or validate --out folder)")
    _check_video()
    try:
        r = replay(a.dir, a.grasp, a.out, a.seconds, a.fps, a.cache_dir)
    except ValueError as e:
        raise InputError(os.path.join(a.dir, "results.json"), str(e)) from None
    print(f"wrote {shown(r['path'])}: grasp {r['grasp']} ({r['verdict']}), {r['frames']} frames "
          f"of {r['seconds']:.2f} s at {r['fps']:g} fps")
    return 0


def _write_copy(a, config, body, first, out):
    """run's outputs for a copy of an earlier body: the first's plan, validation and ranking
    (``first``: its prepared part, results.json document, validation, ranking and folder)
    moved onto it; its ``best`` and best_grasp.json hold the copy's hooks. Returns (Prepared,
    results.json's document, Validation or None, Ranking or None) of the copy."""
    from wiregrasp_batch.pipeline import move_plan_to, move_prepared, move_validation
    from wiregrasp_batch.reporting.results import write_plan, write_validation

    fprep, fdoc, fval, ranking, fout = first
    plan = move_plan_to(fprep.plan, body)
    _check_exports(a, body, plan)
    write_plan(out, plan, a.part, body.file_sha256, config.to_dict(), body, fout)
    prep = move_prepared(fprep, body, plan)
    val = None if fval is None else move_validation(fval, plan.moved_by)
    fsummary = fdoc["summary"]
    summary = {**fsummary, "notes": [*fsummary["notes"], f"a copy of body_{body.copy_of}: its "
                                                         f"validation, moved"]}
    doc = write_validation(out, val, summary, config, prep, a.part, body.file_sha256, body,
                           ranking, moved_by=plan.moved_by,
                           figures_from=None if val is None else fout)
    return prep, doc, val, ranking


MAX_GRASPS = 100_000
"""Most grasps a GRASPS.json may hold (each is validated and, by default, ranked from 16
trials)."""

MAX_GRASPS_BYTES = 64 << 20
"""Largest GRASPS.json read, bytes (checked before parsing): 100000 grasps take ~35 MB."""


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def read_grasps(path):
    """GRASPS.json -> (positions (k, 4, 2), unit directions (k, 4, 2)); InputError if malformed.

    Only a regular file of at most ``MAX_GRASPS_BYTES`` is read, of at most ``MAX_GRASPS``
    grasps; coordinates must be JSON numbers (no strings, no booleans), finite. A hook may
    carry other keys, which are ignored.
    """
    import json

    import numpy as np

    from wiregrasp_batch.planning.loading import read_regular_file

    data = read_regular_file(path, MAX_GRASPS_BYTES, what="grasps file")
    if data.count(b'"x_m"') > 4 * MAX_GRASPS:  # refused before parsing builds them all
        raise InputError(path, f"holds more than the {MAX_GRASPS} grasps a grasps file may "
                               f"hold; split it into several files")
    try:
        doc = json.loads(data)
    except RecursionError:
        raise InputError(path, "not valid JSON (nested too deeply)") from None
    except ValueError as e:
        raise InputError(path, f"not valid JSON ({e})") from None
    if not isinstance(doc, list) or not doc:
        raise InputError(path, "must be a non-empty list of grasps")
    if len(doc) > MAX_GRASPS:
        raise InputError(path, f"holds {len(doc)} grasps, more than the {MAX_GRASPS} a grasps "
                               f"file may hold; split it into several files")
    xy = np.empty((len(doc), 4, 2))
    d = np.empty((len(doc), 4, 2))
    for k, g in enumerate(doc):
        if not isinstance(g, list) or len(g) != 4:
            raise InputError(path, f"grasp {k}: must be a list of four hooks")
        for h, hook in enumerate(g):
            v = hook.get("dir") if isinstance(hook, dict) else None
            ok = (isinstance(hook, dict) and _number(hook.get("x_m")) and _number(hook.get("y_m"))
                  and isinstance(v, list) and len(v) == 2 and all(map(_number, v)))
            if not ok:
                raise InputError(path, f"grasp {k} hook {h}: needs x_m, y_m and dir [dx, dy], "
                                       f"all numbers")
            try:
                p = [float(hook["x_m"]), float(hook["y_m"])]
                v = [float(v[0]), float(v[1])]
            except OverflowError:
                p, v = [np.inf, np.inf], [0.0, 0.0]
            n = float(np.hypot(*v))
            if not (np.all(np.isfinite(p)) and np.isfinite(n) and n > 0):
                raise InputError(path, f"grasp {k} hook {h}: non-finite position or zero "
                                       f"direction")
            xy[k, h] = p
            d[k, h] = [v[0] / n, v[1] / n]
    return xy, d


def _placement_notes(config, part, xy_m) -> list:
    """validate's notes on given hooks ``xy_m`` ((k, 4, 2) m, in GRASPS.json's order) inside
    the part's outline or far from it."""
    from wiregrasp_batch.planning.hooks import hook_geometry
    from wiregrasp_batch.planning.placements import placement_notes

    tip = hook_geometry(config.plan, config.scene, float(part.bounds_m[0, 2])).tip_length_m
    return placement_notes(part.vertices[part.faces][:, :, :2], xy_m, tip)


def cmd_validate(a) -> int:
    from wiregrasp_batch.display import ProgressDisplay
    from wiregrasp_batch.pipeline import prepare

    config = config_from_args(a)
    check_out_dir(a.out)
    placements = read_grasps(a.grasps)
    t0 = time.perf_counter()
    display = ProgressDisplay(a.quiet)
    try:
        prep = prepare(a.part, config, placements=placements, cache_dir=a.cache_dir,
                       progress=display)
        notes = _placement_notes(config, prep.part, placements[0])
        for n in notes:
            log.warning("%s", n)
        doc = _validate_and_write(a, config, prep, t0, progress=display, every=True,
                                  notes=notes)[0]
    finally:
        display.close()
    return 0 if doc["best"] is not None else NO_GRASP_EXIT


def default_bench_part() -> str:
    """The benchmark's default part, angle_block: installed with the package as
    ``wiregrasp_batch.scenes``, or in ``scenes/`` beside the package in a source checkout."""
    from importlib.resources import files

    name = os.path.join("parts", "trimesh__angle_block.STL")
    try:
        return str(files("wiregrasp_batch.scenes") / name)
    except ModuleNotFoundError:  # running from a source checkout
        return os.path.join(os.path.dirname(os.path.dirname(__file__)), "scenes", name)


def _in_range(value, lo, hi, flag) -> None:
    if not lo <= value <= hi:
        raise ParamError(f"{flag} must be between {lo} and {hi}, got {value}")


def cmd_bench(a) -> int:
    from wiregrasp_batch.bench import run_bench

    parts = a.parts or [default_bench_part()]
    for p in parts:
        if not os.path.isfile(p):
            raise InputError(p, "no such file")
    check_out_dir(a.out)
    _in_range(a.lift_s, 0.01, 1000.0, "--lift-s")
    for n in a.sizes or ():
        _in_range(n, 1, 1 << 22, "--sizes")
    _in_range(a.nstep, 2, 10 ** 7, "--nstep")
    _in_range(a.mujoco_nstep, 1, 10 ** 7, "--mujoco-nstep")
    _in_range(a.e2e_combinations, 0, 1 << 22, "--e2e-combinations")
    _in_range(a.rank_top, 0, 1 << 22, "--rank-top")
    _in_range(a.trials, 1, 4096, "--trials")
    rank_n = 4 * a.rank_top if a.rank_combinations is None else a.rank_combinations
    _in_range(rank_n, 0, 1 << 22, "--rank-combinations")
    if a.rule_combinations is not None:
        _in_range(a.rule_combinations, 0, 1 << 31, "--rule-combinations")
    _in_range(a.mujoco_combinations, 0, 1 << 31, "--mujoco-combinations")
    doc = run_bench(parts, a.out, a.sizes, a.nstep, a.mujoco_nstep, a.lift_s, a.cache_dir,
                    a.backend, a.e2e_combinations, (a.rank_top, a.trials, rank_n),
                    a.rule_combinations, a.mujoco_combinations)
    from wiregrasp_batch.bench import to_markdown

    print(to_markdown(doc))
    print(f"wrote {os.path.join(a.out, 'bench.json')} and bench.md")
    return 0


def cmd_sweep(a) -> int:
    from wiregrasp_batch.display import ProgressDisplay
    from wiregrasp_batch.sweep.driver import run_sweep

    config = config_from_args(a)
    if a.workers is not None and not 1 <= a.workers <= 256:
        raise ParamError(f"--workers must be between 1 and 256, got {a.workers}")
    from wiregrasp_batch.physics.validate import check_lift_is_judgeable

    check_lift_is_judgeable(config)
    check_out_dir(a.out)
    display = ProgressDisplay(a.quiet)
    try:
        res = run_sweep(a.inputs, a.out, config, a.cache_dir, a.workers, a.retry_errors, a.ray,
                        progress=display, wait=a.wait)
    except FileNotFoundError as e:
        raise InputError(str(e), "no such file or folder") from None
    finally:
        display.close()
    if res.files == 0:
        raise InputError(" ".join(a.inputs), "no STL files found")
    for line in res.lines(os.path.join(a.out, "results.sqlite")):
        print(line)
    return 1 if res.failed or res.skipped_errors else 0


def cmd_report(a) -> int:
    from wiregrasp_batch.sweep.report import write_report

    if not os.path.isfile(os.path.join(a.out, "results.sqlite")):
        raise InputError(a.out, "no results.sqlite here (run a sweep into it first)")
    r = write_report(a.out)
    print(f"wrote {r['index']} ({r['parts']} parts, {r['combinations']} combinations)")
    return 0


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that it unwinds like Ctrl-C: a sweep kills its
    workers on the way out, the store rolls back a part not yet committed."""


class _Signals:
    """Ctrl-C and SIGTERM for the length of a command (main thread only): each raises in the
    main thread (KeyboardInterrupt, :class:`Terminated`) and is remembered, so that a command
    whose code swallowed the exception (a library catching it) still ends as interrupted."""

    def __init__(self):
        import threading

        self.caught = []  # the signal numbers received
        self.old = {}
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self.old[signum] = signal.signal(signum, self._raise)

    def _raise(self, signum, frame):
        self.caught.append(signum)
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    def restore(self) -> None:
        for signum, handler in self.old.items():
            signal.signal(signum, handler)


def _interrupted(path, term: bool) -> int:
    sys.stderr.write(f"error: {path}: {'terminated' if term else 'interrupted'}\n")
    return 128 + (signal.SIGTERM if term else signal.SIGINT)


def main(argv=None) -> int:
    signals = _Signals()
    where = ["wiregrasp_batch"]  # what the lines name: the part, or --out (set once parsed)
    try:
        try:
            return _run(argv, signals, where)
        finally:
            signals.restore()
    except KeyboardInterrupt as e:  # one arriving as the command ends (or while parsing)
        return _interrupted(where[0], isinstance(e, Terminated))


def _run(argv, signals: _Signals, where: list) -> int:
    a = build_parser().parse_args(argv)
    path = (getattr(a, "part", None) or getattr(a, "out", None) or "wiregrasp_batch")
    where[0] = path
    level = logging.INFO if a.verbose else logging.WARNING
    handler = _OneLineLog(path, level)
    log.addHandler(handler)
    log.setLevel(level)
    log.propagate = False
    try:
        code = a.func(a)
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM (after the sweep's workers are gone)
        return _interrupted(path, isinstance(e, Terminated))
    except Exception as e:
        if signals.caught:  # an error raised while a Ctrl-C or SIGTERM unwound the command
            return _interrupted(path, signals.caught[-1] == signal.SIGTERM)
        return _error_line(a, path, e)
    finally:
        log.removeHandler(handler)
    if signals.caught:  # a Ctrl-C that some library swallowed: still an interruption
        return _interrupted(path, signals.caught[-1] == signal.SIGTERM)
    return code


def _error_line(a, path, e: Exception) -> int:
    """The one line of an error that ended a command; returns the exit status (2: bad input
    or parameters; 1: an output that cannot be written, a failed decomposition or simulation,
    an internal error)."""
    if isinstance(e, InputError):
        sys.stderr.write(f"error: {e.path}: {e.message}\n")
        return 2
    if isinstance(e, ParamError):
        sys.stderr.write(f"error: {path}: {e}\n")
        return 2
    if isinstance(e, OutputError):  # a full disk, a read-only folder: what failed, in its words
        sys.stderr.write(f"error: {e.path}: {e.message}\n")
        return 1
    if isinstance(e, (DecompositionError, SimulationError)):
        sys.stderr.write(f"error: {path}: {e}\n")
        return 1
    if isinstance(e, OSError) and e.filename is not None and not a.debug:
        sys.stderr.write(f"error: {shown(os.fsdecode(e.filename))}: {e.strerror}\n")
        return 1
    return _internal(a, path, e)


def _internal(a, path, e) -> int:
    """An internal error: one line unless --debug."""
    if a.debug:
        raise e
    sys.stderr.write(f"error: {path}: internal error: {type(e).__name__}: {e} "
                     f"(rerun with --debug for the traceback)\n")
    return 1
