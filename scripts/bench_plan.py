"""Planning benchmark: per-part time and quadruple throughput, next to the paper's Algorithm 1
(dilate-until-the-count-fits loop) and a naive itertools enumeration, as ratios from one run.

    python scripts/bench_plan.py [--parts DIR] [--out bench_plan.md] [--naive-cap 200000]

Runs on one core (OpenCV and BLAS threads set to 1). Speed is reported, never asserted.
"""

from __future__ import annotations

import argparse
import glob
import itertools
import math
import os
import platform
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from wiregrasp_batch.params import PlanParams  # noqa: E402
from wiregrasp_batch.planning.loading import read_stl  # noqa: E402
from wiregrasp_batch.planning.plan import plan_part  # noqa: E402
from wiregrasp_batch.planning.quadruples import find_quadruples  # noqa: E402

cv2.setNumThreads(1)


def paper_algorithm_1(silhouette, n_target, n_iter0, max_extra=400):
    """The paper's Algorithm 1: dilate n_iter times from scratch, subsample c[::r] with
    r = max(1, len(c) // n_target), and grow n_iter until exactly n_target + 1 points come out.

    Returns (points (k, 2) px, n_iter used, loop passes).
    """
    kernel = np.ones((3, 3), np.uint8)
    n_iter = n_iter0
    for passes in range(1, max_extra + 1):
        ib = (silhouette > 0).astype(np.uint8)
        ib = cv2.dilate(ib, kernel, iterations=n_iter)
        contours, _ = cv2.findContours(ib, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        pts = []
        for c in contours:
            r = max(1, len(c) // n_target)
            pts.extend(c[::r, 0, :].tolist())
        if len(pts) == n_target + 1:
            return np.array(pts), n_iter, passes
        n_iter += 1
    return np.array(pts), n_iter, max_extra


def naive_quadruples(xy, usable, c, r, g, cap):
    """itertools over the 4-combinations of usable points, Python checks (first ``cap``)."""
    n = len(xy)
    hits = seen = 0
    for quad in itertools.combinations(np.flatnonzero(usable).tolist(), 4):
        seen += 1
        if seen > cap:
            break
        i, j, k, l = quad
        if min(j - i, k - j, l - k, n - (l - i)) < g:
            continue
        poly = [xy[a] - c for a in quad]
        inside = False
        area2 = sx = sy = 0.0
        for a in range(4):
            (x1, y1), (x2, y2) = poly[a], poly[(a + 1) % 4]
            if (y1 > 0) != (y2 > 0) and x1 - y1 * (x2 - x1) / (y2 - y1) > 0:
                inside = not inside
            cr = x1 * y2 - x2 * y1
            area2 += cr
            sx += (x1 + x2) * cr
            sy += (y1 + y2) * cr
        if inside and area2 != 0 and sx * sx + sy * sy <= 9 * r * r * area2 * area2:
            hits += 1
    return min(seen, cap), hits


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--parts", default=os.path.join(here, "..", "..", "shared", "parts"))
    ap.add_argument("--out", default=None, help="write the Markdown table here too")
    ap.add_argument("--naive-cap", type=int, default=200_000,
                    help="combinations the naive enumeration looks at per part")
    a = ap.parse_args()
    files = sorted(f for f in glob.glob(os.path.join(a.parts, "*")) if f.lower().endswith(".stl"))
    params = PlanParams()
    rows = []
    if files:  # warm-up: imports and first-call overheads stay out of the first part's time
        plan_part(files[0], read_stl(files[0]).triangles, params)
    for f in files:
        raw = read_stl(f)
        t0 = time.perf_counter()
        plan = plan_part(f, raw.triangles, params)
        t_plan = time.perf_counter() - t0
        c = plan.candidates
        n_use = int(c.usable.sum())
        t0 = time.perf_counter()
        quads = find_quadruples(c.xy_m, c.usable, plan.centroid_m, plan.max_distance_m,
                                params.min_interval)
        t_q = time.perf_counter() - t0
        n_comb = math.comb(n_use, 4)
        offset_px = int(round(params.offset_m * plan.frame.scale_px_per_m))
        t0 = time.perf_counter()
        _, n_iter, passes = paper_algorithm_1(plan.silhouette_px, params.n_target, offset_px)
        t_alg1 = time.perf_counter() - t0
        t_alg1_ours = plan.timings_s["offset"] + plan.timings_s["contour"]
        t0 = time.perf_counter()
        seen, _ = naive_quadruples(c.xy_m, c.usable, plan.centroid_m, plan.max_distance_m,
                                   params.min_interval, a.naive_cap)
        t_naive = time.perf_counter() - t0
        naive_rate = seen / t_naive if seen else float("nan")
        fast_rate = n_comb / max(t_q, 1e-9) if n_comb else float("nan")
        rows.append((os.path.basename(f), len(raw.triangles), n_use, len(quads), t_plan, t_q,
                     fast_rate, naive_rate, t_alg1, passes, t_alg1_ours))
        print(f"{rows[-1][0]}: plan {t_plan:.3f} s, quads {t_q:.3f} s", file=sys.stderr)

    n = 201
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    xy = 0.05 * np.stack([np.cos(-t), np.sin(-t)], axis=1)
    t0 = time.perf_counter()
    k = find_quadruples(xy, np.ones(n, bool), [0, 0], 0.03 * 0.1414, 2)
    t_200 = time.perf_counter() - t0

    lines = [f"Planning benchmark, one core of {platform.processor() or platform.machine()} "
             f"({os.cpu_count()} cores), Python {platform.python_version()}, defaults "
             f"(bitmap 2500, n_target 80).", "",
             "Combinations/s count the 4-sets of usable points looked at. Algorithm 1 is the "
             "paper's dilate-and-count loop (3x3 square element); ours is the exact Euclidean "
             "offset (distance transform) plus arc-length resampling.", "",
             "| part | triangles | usable pts | quadruples | plan s | quads s | "
             "combos/s vectorised | combos/s itertools | speed-up | Alg. 1 s (passes) | "
             "ours offset+contour s | ours / Alg. 1 |", "|" + "---|" * 12]
    for r in rows:
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]:.3f} | {r[5]:.3f} | "
                     f"{r[6]:.3g} | {r[7]:.3g} | {r[6] / r[7]:.0f}x | {r[8]:.2f} ({r[9]}) | "
                     f"{r[10]:.3f} | {r[10] / max(r[8], 1e-9):.1f}x |")
    lines += ["", f"C(201, 4) = {math.comb(201, 4):,} combinations of a circle "
              f"(all usable) filtered in {t_200:.2f} s ({len(k):,} valid)."]
    text = "\n".join(lines)
    print(text)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
