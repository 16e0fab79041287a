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
from wiregrasp_batch.params import DILATIONS, ORIENTATIONS, UNITS, Config, PlanParams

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
    return p


class _OneLineWarnings(logging.Handler):
    def __init__(self, path):
        super().__init__(logging.WARNING)
        self.path = path

    def emit(self, record):
        sys.stderr.write(f"warning: {self.path}: {record.getMessage()}\n")


def _plan(a, config):
    from wiregrasp_batch.planning import plan_file

    raw, plan = plan_file(a.part, config.plan)
    part = plan.part
    if config.plan.units == "auto":
        ext = (part.bounds_m[1] - part.bounds_m[0]) / part.scale_to_m
        print(f"units: auto -> {part.units} (extents {ext[0]:.4g} x {ext[1]:.4g} x "
              f"{ext[2]:.4g} in file units)")
    if not part.watertight:
        log.warning("mesh is not watertight: centroid from the silhouette's area, not the "
                    "centre of mass")
    return raw, plan


def cmd_plan(a) -> int:
    from wiregrasp_batch.results import export_grasp, write_plan

    config = Config(plan=_plan_params(a))
    t0 = time.perf_counter()
    raw, plan = _plan(a, config)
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


def main(argv=None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    path = getattr(a, "part", None) or getattr(a, "out", None) or "wiregrasp_batch"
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
