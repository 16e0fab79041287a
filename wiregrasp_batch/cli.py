"""Command-line interface: ``python -m wiregrasp_batch {plan,run,validate,...}``.

Bad input or bad parameters print one line, ``error: <file>: <what is wrong>``, and exit 2.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time

from wiregrasp_batch.errors import InputError, ParamError, SimulationError
from wiregrasp_batch.params import (
    DILATIONS,
    ORIENTATIONS,
    UNITS,
    Config,
    PlanParams,
    SceneParams,
    SimParams,
)
from wiregrasp_batch.physics.decompose import DecompositionError

log = logging.getLogger("wiregrasp_batch")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2."""

    def error(self, message):
        sys.stderr.write(f"error: {self.prog}: {message}\n")
        sys.exit(2)


def _add_plan_options(p):
    g = p.add_argument_group("planning")
    g.add_argument("--units", choices=UNITS, default="auto",
                   help="unit of the STL coordinates (default auto: decided from the extents)")
    g.add_argument("--orientation", choices=ORIENTATIONS, default="as-is",
                   help="as printed, or resting flat on its largest stable face")
    g.add_argument("--bitmap-size", type=int, default=2500, help="bitmap width = height, px")
    g.add_argument("--pixels-per-mm", type=float, default=None,
                   help="bitmap scale (default: part plus offset fills ~80%% of the bitmap)")
    g.add_argument("--wire-diameter-mm", type=float, default=0.8)
    g.add_argument("--clearance-mm", type=float, default=1.1,
                   help="gap between wire and part; offset = wire radius + clearance")
    g.add_argument("--dilation", choices=DILATIONS, default="exact",
                   help="exact Euclidean offset, or the paper's iterative 3x3 dilation")
    g.add_argument("--n-target", type=int, default=80, help="contour resampled to n+1 points")
    g.add_argument("--convex-angle-deg", type=float, default=10.0)
    g.add_argument("--min-interval", type=int, default=2, help="min cyclic index gap")
    g.add_argument("--distance-factor", type=float, default=0.03,
                   help="max polygon-centroid distance / XY bounding-box diagonal")


def _plan_params(a) -> PlanParams:
    return PlanParams(units=a.units, orientation=a.orientation, bitmap_size_px=a.bitmap_size,
                      pixels_per_mm=a.pixels_per_mm, wire_diameter_mm=a.wire_diameter_mm,
                      clearance_mm=a.clearance_mm, dilation=a.dilation, n_target=a.n_target,
                      convex_angle_deg=a.convex_angle_deg, min_interval=a.min_interval,
                      distance_factor=a.distance_factor)


def _add_sim_options(p):
    g = p.add_argument_group("physics scene")
    g.add_argument("--coacd-threshold", type=float, default=0.05, help="CoACD concavity")
    g.add_argument("--max-hull-vertices", type=int, default=64, help="per convex piece")
    g.add_argument("--max-pieces", type=int, default=32, help="cap on convex pieces")
    g.add_argument("--density-kg-m3", type=float, default=4500.0,
                   help="part density (green binder-jet steel)")
    g.add_argument("--friction", type=float, default=0.8,
                   help="sliding friction of part, wires and bed")
    g.add_argument("--tip-length-mm", type=float, default=None,
                   help="bent tip length (default: offset + 3 mm, reaching 3 mm under the part)")
    g.add_argument("--tip-gap-mm", type=float, default=0.5,
                   help="gap between tip top and part bottom at the start")
    g.add_argument("--cache-dir", default=None,
                   help="decomposition cache (default $WIREGRASP_CACHE_DIR or "
                        "~/.cache/wiregrasp_batch)")
    g = p.add_argument_group("lift and verdicts")
    g.add_argument("--backend", choices=("auto", "cuda", "cpu", "mujoco"), default="auto",
                   help="auto: CUDA if present else Warp CPU; mujoco: MuJoCo C rollout")
    g.add_argument("--timestep-s", type=float, default=0.0005)
    g.add_argument("--settle-s", type=float, default=0.1, help="rest before the lift starts")
    g.add_argument("--lift-speed-mm-s", type=float, default=100.0)
    g.add_argument("--lift-height-mm", type=float, default=800.0)
    g.add_argument("--lift-s", type=float, default=10.0, help="simulated seconds in all")
    g.add_argument("--fall-threshold-mm", type=float, default=5.0)
    g.add_argument("--tilt-threshold-deg", type=float, default=10.0)
    g.add_argument("--max-worlds", type=int, default=16384, help="worlds stepped at once")
    g.add_argument("--max-combinations", type=int, default=None,
                   help="validate a reproducible random subset of this many")
    g.add_argument("--seed", type=int, default=0, help="seed of that subset")
    g.add_argument("--solver-iterations", type=int, default=8,
                   help="Newton iterations per step at most (docs/PERF_NOTES.md: 8 against "
                        "20, speed and verdicts)")
    g.add_argument("--ls-iterations", type=int, default=50, help="line-search iterations")
    g.add_argument("--nconmax", type=int, default=None, help="contacts per world (auto)")
    g.add_argument("--njmax", type=int, default=None, help="constraint rows per world (auto)")
    g.add_argument("--keep-failed", action="store_true",
                   help="simulate failed grasps to the end (default: park them at the failure; "
                        "same verdicts, less work)")
    g.add_argument("--cpu-tail-worlds", type=int, default=256,
                   help="auto on a GPU: the last N undecided worlds finish on MuJoCo C (0: never)")
    g.add_argument("--gpu-min-worlds", type=int, default=None,
                   help="auto on a GPU: at most N combinations run on MuJoCo C from the start "
                        "(default 64 per core)")
    g.add_argument("--deterministic", action="store_true",
                   help="GPU runs repeat bit for bit (mujoco_warp's deterministic mode; slower)")


def config_from_args(a) -> Config:
    """The Config of parsed ``run``/``validate``/``sweep`` arguments."""
    plan = _plan_params(a) if hasattr(a, "n_target") else PlanParams(
        units=a.units, orientation=a.orientation, wire_diameter_mm=a.wire_diameter_mm,
        clearance_mm=a.clearance_mm)
    scene = SceneParams(coacd_threshold=a.coacd_threshold, max_hull_vertices=a.max_hull_vertices,
                        max_pieces=a.max_pieces, density_kg_m3=a.density_kg_m3,
                        friction=a.friction, wire_diameter_mm=a.wire_diameter_mm,
                        tip_length_mm=a.tip_length_mm, tip_gap_mm=a.tip_gap_mm)
    sim = SimParams(backend=a.backend, timestep_s=a.timestep_s, settle_s=a.settle_s,
                    lift_speed_mm_s=a.lift_speed_mm_s, lift_height_mm=a.lift_height_mm,
                    lift_s=a.lift_s, fall_threshold_mm=a.fall_threshold_mm,
                    tilt_threshold_deg=a.tilt_threshold_deg, max_worlds=a.max_worlds,
                    max_combinations=a.max_combinations, seed=a.seed, nconmax=a.nconmax,
                    njmax=a.njmax, solver_iterations=a.solver_iterations,
                    ls_iterations=a.ls_iterations, retire_failed=not a.keep_failed,
                    deterministic=a.deterministic, cpu_tail_worlds=a.cpu_tail_worlds,
                    gpu_min_worlds=a.gpu_min_worlds)
    return Config(plan=plan, scene=scene, sim=sim)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="wiregrasp_batch",
                description="Find and prove grasps for four-wire grippers from STL files.")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    pl = sub.add_parser("plan", help="candidate points and every valid quadruple of a part",
                        description="Plan grasps: silhouette, offset contour, candidate points, "
                                    "valid quadruples. Writes plan.json and candidates.png.")
    pl.add_argument("part", help="STL file (binary or ASCII)")
    pl.add_argument("--out", required=True, help="output folder")
    pl.add_argument("--export-grasp", type=int, action="append", default=[], metavar="K",
                    help="also write quadruple K merged with its hooks as GLB and STL "
                         "(repeatable)")
    _add_plan_options(pl)
    pl.set_defaults(func=cmd_plan)

    rn = sub.add_parser("run", help="plan a part, then validate every quadruple in physics",
                        description="Plan, then lift every valid quadruple in one batched "
                                    "simulation. Writes plan.json, candidates.png, results.json, "
                                    "combinations.csv, scene.xml and best_grasp.png.")
    rn.add_argument("part", help="STL file (binary or ASCII)")
    rn.add_argument("--out", required=True, help="output folder")
    _add_plan_options(rn)
    _add_sim_options(rn)
    rn.set_defaults(func=cmd_run)

    va = sub.add_parser("validate", help="validate given hook placements on a part",
                        description="Lift given grasps. GRASPS.json: a list of grasps, each a "
                                    "list of four {x_m, y_m, dir: [dx, dy]} in the part frame of "
                                    "plan.json.")
    va.add_argument("part", help="STL file")
    va.add_argument("--grasps", required=True, help="GRASPS.json")
    va.add_argument("--out", required=True, help="output folder")
    va.add_argument("--units", choices=UNITS, default="auto")
    va.add_argument("--orientation", choices=ORIENTATIONS, default="as-is")
    va.add_argument("--wire-diameter-mm", type=float, default=0.8)
    va.add_argument("--clearance-mm", type=float, default=1.1)
    _add_sim_options(va)
    va.set_defaults(func=cmd_validate)

    be = sub.add_parser("bench", help="throughput benchmark: Warp vs MuJoCo C, end to end",
                        description="Measure simulation throughput (world-steps/s) of the Warp "
                                    "backend and of MuJoCo C on the same worlds, a part's "
                                    "end-to-end validation and planning. Writes bench.json and "
                                    "bench.md.")
    be.add_argument("--parts", nargs="+", default=None,
                    help="STL files (default: the example part)")
    be.add_argument("--out", default="bench_out")
    be.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="nworld sizes (default: 256 to 65536 on a GPU, as memory allows; "
                         "16 64 256 on a CPU)")
    be.add_argument("--nstep", type=int, default=1001, help="Warp steps per size")
    be.add_argument("--mujoco-nstep", type=int, default=200, help="MuJoCo C steps per size")
    be.add_argument("--lift-s", type=float, default=10.0, help="end-to-end simulated seconds")
    be.add_argument("--e2e-combinations", type=int, default=300,
                    help="quadruples of the first part's end to end (0: no end to end)")
    be.add_argument("--backend", choices=("auto", "cuda", "cpu"), default="auto")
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
    sw.add_argument("--quiet", action="store_true", help="log lines instead of a progress bar")
    _add_plan_options(sw)
    _add_sim_options(sw)
    sw.set_defaults(func=cmd_sweep)

    rp = sub.add_parser("report", help="HTML report and CSVs of a sweep",
                        description="Write OUT/report/index.html, parts.csv, combinations.csv.")
    rp.add_argument("out", metavar="OUT")
    rp.set_defaults(func=cmd_report)
    return p


class _OneLineWarnings(logging.Handler):
    def __init__(self, path):
        super().__init__(logging.WARNING)
        self.path = path

    def emit(self, record):
        sys.stderr.write(f"warning: {self.path}: {record.getMessage()}\n")


def _report_plan(config, plan) -> None:
    """Print the units chosen by ``--units auto``; warn about a mesh that is not watertight."""
    part = plan.part
    if config.plan.units == "auto":
        ext = (part.bounds_m[1] - part.bounds_m[0]) / part.scale_to_m
        print(f"units: auto -> {part.units} (extents {ext[0]:.4g} x {ext[1]:.4g} x "
              f"{ext[2]:.4g} in file units)")
    if not part.watertight:
        log.warning("mesh is not watertight: centroid from the silhouette's area, not the "
                    "centre of mass")


def cmd_plan(a) -> int:
    from wiregrasp_batch.pipeline import plan as plan_part_file
    from wiregrasp_batch.reporting.results import export_grasp, write_plan

    config = Config(plan=_plan_params(a))
    t0 = time.perf_counter()
    raw, plan = plan_part_file(a.part, config)
    _report_plan(config, plan)
    n_quads = len(plan.quadruples)
    for k in a.export_grasp:
        if not 0 <= k < n_quads:
            raise InputError(a.part, f"--export-grasp {k}: the plan has {n_quads} quadruples "
                                     f"(valid: 0..{n_quads - 1})" if n_quads else
                             f"--export-grasp {k}: the plan has no quadruples")
    plan.timings_s["total"] = time.perf_counter() - t0
    write_plan(a.out, plan, a.part, raw.sha256, config.to_dict())
    for k in a.export_grasp:
        export_grasp(a.out, plan, k, config.scene)
    c = plan.candidates.counts()
    print(f"{os.path.basename(a.part)}: {len(plan.candidates.xy_m)} points ({c['concave']} "
          f"concave, {c['flat']} flat, {c['convex']} convex), {n_quads} valid quadruples, "
          f"centroid from {plan.centroid_source.replace('_', ' ')}, "
          f"{plan.timings_s['total']:.2f} s")
    print(f"wrote {os.path.join(a.out, 'plan.json')} and candidates.png")
    return 0


def _print_summary(name, summary):
    rows = [("number of valid candidate points", "-" if summary["n_candidates"] is None
             else summary["n_candidates"]),
            ("number of valid combinations", summary["n_combinations"]
             if summary.get("n_valid_combinations") in (None, summary["n_combinations"])
             else f"{summary['n_valid_combinations']} ({summary['n_combinations']} validated: "
                  f"a seeded subset)"),
            ("number of cases falling", summary["n_fall"]),
            ("number of cases tilting", summary["n_tilt"]),
            ("number of cases unstable", summary["n_unstable"]),
            ("number of success combinations", summary["n_success"]),
            ("success rate", "-" if summary["success_rate"] is None
             else f"{100 * summary['success_rate']:.1f} %")]
    width = max(len(r[0]) for r in rows)
    print(f"{name}  ({summary['backend']} on {summary['device']}, "
          f"{summary['sim_seconds']:g} s simulated at dt {summary['timestep_s']:g} s, "
          f"{summary['wall_seconds']:.1f} s wall)")
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
    pen = summary["max_rest_penetration_mm"]
    if pen is not None:
        lim = summary["penetration_limit_mm"]
        print(f"  {'max wire penetration (mm)':<{width}}  {pen:.4f} (target < {0.1 * lim:g}, "
              f"untrusted above {lim:g})")
    for n in summary["notes"]:
        print(f"  note: {n}")


def _validate_and_write(a, config, prep, t_start):
    from wiregrasp_batch.pipeline import validate
    from wiregrasp_batch.reporting.results import validation_summary, write_validation

    if prep.n_grasps == 0:
        raise InputError(a.part, "no valid quadruple to validate")
    val = validate(prep, config, cache_dir=a.cache_dir)
    summary = validation_summary(val, prep.n_candidates, time.perf_counter() - t_start,
                                 config.sim, prep.n_valid)
    write_validation(a.out, val, summary, config.to_dict(), prep.indices, a.part, prep.sha256)
    _print_summary(os.path.basename(a.part), summary)
    print(f"wrote {os.path.join(a.out, 'results.json')}, combinations.csv, scene.xml, "
          f"best_grasp.png")
    return val, summary


def cmd_run(a) -> int:
    from wiregrasp_batch.pipeline import prepare
    from wiregrasp_batch.reporting.results import write_plan

    config = config_from_args(a)
    t0 = time.perf_counter()

    def on_plan(raw, plan):
        _report_plan(config, plan)
        write_plan(a.out, plan, a.part, raw.sha256, config.to_dict())

    prep = prepare(a.part, config, cache_dir=a.cache_dir, on_plan=on_plan)
    _validate_and_write(a, config, prep, t0)
    return 0


def read_grasps(path):
    """GRASPS.json -> (positions (k, 4, 2), unit directions (k, 4, 2)); InputError if malformed."""
    import json

    import numpy as np

    if not os.path.isfile(path):
        raise InputError(path, "no such file")
    try:
        with open(path) as f:
            doc = json.load(f)
    except (OSError, ValueError) as e:
        raise InputError(path, f"not valid JSON ({e})") from None
    if not isinstance(doc, list) or not doc:
        raise InputError(path, "must be a non-empty list of grasps")
    xy, d = [], []
    for k, g in enumerate(doc):
        if not isinstance(g, list) or len(g) != 4:
            raise InputError(path, f"grasp {k}: must be a list of four hooks")
        for h, hook in enumerate(g):
            try:
                p = [float(hook["x_m"]), float(hook["y_m"])]
                v = [float(hook["dir"][0]), float(hook["dir"][1])]
            except (KeyError, TypeError, ValueError, IndexError):
                raise InputError(path, f"grasp {k} hook {h}: needs x_m, y_m and dir [dx, dy]"
                                 ) from None
            n = float(np.hypot(*v))
            if not (np.all(np.isfinite(p)) and np.isfinite(n) and n > 0):
                raise InputError(path, f"grasp {k} hook {h}: non-finite position or zero "
                                       f"direction")
            xy.append(p)
            d.append([v[0] / n, v[1] / n])
    return np.array(xy).reshape(-1, 4, 2), np.array(d).reshape(-1, 4, 2)


def cmd_validate(a) -> int:
    from wiregrasp_batch.pipeline import prepare

    config = config_from_args(a)
    placements = read_grasps(a.grasps)
    t0 = time.perf_counter()
    prep = prepare(a.part, config, placements=placements, cache_dir=a.cache_dir)
    _validate_and_write(a, config, prep, t0)
    return 0


def cmd_bench(a) -> int:
    from wiregrasp_batch.bench import run_bench

    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    parts = a.parts or [os.path.join(here, "examples", "angle_block.stl")]
    for p in parts:
        if not os.path.isfile(p):
            raise InputError(p, "no such file")
    from wiregrasp_batch.params import _between

    for n in a.sizes or ():
        _between(n, 1, 1 << 22, "--sizes")
    _between(a.nstep, 2, 10 ** 7, "--nstep")
    _between(a.mujoco_nstep, 1, 10 ** 7, "--mujoco-nstep")
    _between(a.e2e_combinations, 0, 1 << 22, "--e2e-combinations")
    doc = run_bench(parts, a.out, a.sizes, a.nstep, a.mujoco_nstep, a.lift_s, a.cache_dir,
                    a.backend, a.e2e_combinations)
    from wiregrasp_batch.bench import to_markdown

    print(to_markdown(doc))
    print(f"wrote {os.path.join(a.out, 'bench.json')} and bench.md")
    return 0


def cmd_sweep(a) -> int:
    from wiregrasp_batch.sweep.driver import run_sweep

    config = config_from_args(a)
    if a.workers is not None and not 1 <= a.workers <= 256:
        raise ParamError(f"--workers must be between 1 and 256, got {a.workers}")
    from wiregrasp_batch.physics.validate import check_lift_is_judgeable

    check_lift_is_judgeable(config)
    try:
        res = run_sweep(a.inputs, a.out, config, a.cache_dir, a.workers, a.retry_errors, a.quiet,
                        a.ray)
    except FileNotFoundError as e:
        raise InputError(str(e), "no such file or folder") from None
    if res["files"] == 0:
        raise InputError(" ".join(a.inputs), "no STL files found")
    rows = res["rows"]
    print(f"sweep: {res['files']} files, {res['done']} done, {res['failed']} failed, "
          f"{res['skipped']} skipped (already in {os.path.join(a.out, 'results.sqlite')}"
          + (f", {res['skipped_errors']} of them failed earlier: --retry-errors retries them)"
             if res["skipped_errors"] else ")"))
    if rows:
        w = max(len(os.path.basename(r["path"])) for r in rows)
        for r in rows:
            name = os.path.basename(r["path"])
            if r["status"] == "done":
                print(f"  {name:<{w}}  done   {r['n_combinations']:>7} combinations  "
                      f"{100 * (r['success_rate'] or 0):5.1f} % success  {r['wall_s']:7.1f} s")
            else:
                print(f"  {name:<{w}}  ERROR  {r['error']}")
    return 1 if res["failed"] or res["skipped_errors"] else 0


def cmd_report(a) -> int:
    from wiregrasp_batch.reporting.report import write_report

    if not os.path.exists(os.path.join(a.out, "results.sqlite")):
        raise InputError(a.out, "no results.sqlite here (run a sweep into it first)")
    r = write_report(a.out)
    print(f"wrote {r['index']} ({r['parts']} parts, {r['combinations']} combinations)")
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    path = (getattr(a, "part", None) or getattr(a, "out", None) or "wiregrasp_batch")
    handler = _OneLineWarnings(path)
    log.addHandler(handler)
    log.setLevel(logging.INFO if getattr(a, "verbose", False) else logging.WARNING)
    log.propagate = False
    try:
        return a.func(a)
    except InputError as e:
        sys.stderr.write(f"error: {e.path}: {e.message}\n")
        return 2
    except ParamError as e:
        sys.stderr.write(f"error: {path}: {e}\n")
        return 2
    except DecompositionError as e:
        sys.stderr.write(f"error: {path}: {e}\n")
        return 1
    except SimulationError as e:
        sys.stderr.write(f"error: {path}: {e}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write(f"error: {path}: interrupted\n")
        return 130
    except Exception as e:  # an internal error: one line unless --debug
        if a.debug:
            raise
        sys.stderr.write(f"error: {path}: internal error: {type(e).__name__}: {e} "
                         f"(rerun with --debug for the traceback)\n")
        return 1
    finally:
        log.removeHandler(handler)
