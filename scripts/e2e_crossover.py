"""End to end on the GPU and on MuJoCo C (all cores) at growing numbers of combinations, side
by side in one run, to place the crossover that ``--backend auto`` should use.

    python scripts/e2e_crossover.py OUT [--part STL] [--sizes 300 1000 3000] [--lift-s 10]

Writes OUT/e2e_crossover.json and .md: per size the wall time of each backend's full
validation (failed worlds parked on Warp, dropped from the rollout on MuJoCo C), its stages,
the speed ratio and how many verdicts agree. Speed is reported, never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from wiregrasp_batch.bench import _cpu_name, _prepare, compare_end_to_end  # noqa: E402
from wiregrasp_batch.params import Config, SimParams  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--part", default="examples/angle_block.stl")
    ap.add_argument("--sizes", type=int, nargs="+", default=[300, 1000, 3000])
    ap.add_argument("--lift-s", type=float, default=10.0)
    ap.add_argument("--warp", default="auto", choices=("auto", "cuda", "cpu"))
    ap.add_argument("--tails", type=int, nargs="+", default=[256, 1024],
                    help="--cpu-tail-worlds values to time `auto` at (on a GPU)")
    ap.add_argument("--cache-dir", default=None)
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    from wiregrasp_batch.physics.warp_batch import resolve_device

    warp = "cuda" if resolve_device(a.warp).startswith("cuda") else "cpu"
    base = Config(sim=SimParams(backend=warp, lift_s=a.lift_s))
    prepared = _prepare(a.part, a.cache_dir, base)
    nq = len(prepared[1].xy_m)
    doc = {"cpu": _cpu_name(), "cpu_cores": os.cpu_count(), "part": os.path.basename(a.part),
           "n_quadruples": nq, "lift_s": a.lift_s, "rows": []}
    for n in a.sizes:
        if n > nq:
            print(f"e2e_crossover: {n} > {nq} quadruples, skipped", flush=True)
            continue
        runs = [(warp, {"backend": warp}), ("mujoco", {"backend": "mujoco"})]
        if warp == "cuda":
            runs += [(f"auto_tail{k}",
                      {"backend": "auto", "cpu_tail_worlds": k, "gpu_min_worlds": 0})
                     for k in a.tails]
        row = {"n_combinations": n, **compare_end_to_end(
            a.part, prepared, runs, a.lift_s, a.cache_dir, n, "verdicts_equal_to_warp",
            lambda key, r, n=n: print("e2e_crossover:", n, key, json.dumps(r), flush=True))}
        row["mujoco_speedup"] = row[warp]["wall_s"] / row["mujoco"]["wall_s"]
        doc["rows"].append(row)
        _save(doc, a.out, warp)
    _save(doc, a.out, warp)


def _save(doc, out, warp):
    with open(os.path.join(out, "e2e_crossover.json"), "w") as f:
        json.dump(doc, f, indent=1)
    lines = [f"{doc['part']}, {doc['lift_s']:g} s lift; CPU {doc['cpu']} ({doc['cpu_cores']} "
             f"cores)", "", f"| combinations | {warp} wall s | MuJoCo C wall s | MuJoCo C "
             "speed-up | verdicts equal | successes (warp / C) |", "|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        lines.append(f"| {r['n_combinations']} | {r[warp]['wall_s']:.2f} | "
                     f"{r['mujoco']['wall_s']:.2f} | {r['mujoco_speedup']:.2f} | "
                     f"{100 * r['mujoco']['verdicts_equal_to_warp']:.1f} % | "
                     f"{r[warp]['counts']['success']} / {r['mujoco']['counts']['success']} |")
    autos = sorted({k for r in doc["rows"] for k in r if k.startswith("auto_tail")})
    if autos:
        lines += ["", "| combinations | " + " | ".join(
            f"auto, --cpu-tail-worlds {k[9:]}: wall s (verdicts equal to {warp})" for k in autos)
            + " |", "|---" * (len(autos) + 1) + "|"]
        for r in doc["rows"]:
            lines.append(f"| {r['n_combinations']} | " + " | ".join(
                f"{r[k]['wall_s']:.2f} ({100 * r[k]['verdicts_equal_to_warp']:.1f} %)"
                if k in r else "-" for k in autos) + " |")
    if doc["rows"]:
        lines += ["", f"{warp} device: {doc['rows'][0][warp]['device']}"]
    with open(os.path.join(out, "e2e_crossover.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
