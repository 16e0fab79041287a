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

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from wiregrasp_batch.bench import _cpu_name, _prepare, end_to_end  # noqa: E402
from wiregrasp_batch.params import Config, SimParams  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--part", default="examples/angle_block.stl")
    ap.add_argument("--sizes", type=int, nargs="+", default=[300, 1000, 3000])
    ap.add_argument("--lift-s", type=float, default=10.0)
    ap.add_argument("--warp", default="auto", choices=("auto", "cuda", "cpu"))
    ap.add_argument("--cache-dir", default=None)
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    from wiregrasp_batch.simulation import resolve_device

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
        row, codes = {"n_combinations": n}, {}
        for be in (warp, "mujoco") + (("auto",) if warp == "cuda" else ()):
            cfg = Config(sim=SimParams(backend=be, lift_s=a.lift_s))
            e, codes[be] = end_to_end(a.part, cfg, a.cache_dir, n, prepared)
            row[be] = {k: e[k] for k in ("wall_s", "stages_s", "counts", "device")}
            print("e2e_crossover:", n, be, json.dumps(row[be]), flush=True)
        row["mujoco_speedup"] = row[warp]["wall_s"] / row["mujoco"]["wall_s"]
        row["verdicts_equal"] = float(np.mean(codes[warp] == codes["mujoco"]))
        if "auto" in row:
            row["auto_speedup"] = row[warp]["wall_s"] / row["auto"]["wall_s"]
            row["auto_verdicts_equal"] = float(np.mean(codes[warp] == codes["auto"]))
        doc["rows"].append(row)
        _save(doc, a.out, warp)
    _save(doc, a.out, warp)


def _save(doc, out, warp):
    with open(os.path.join(out, "e2e_crossover.json"), "w") as f:
        json.dump(doc, f, indent=1)
    lines = [f"{doc['part']}, {doc['lift_s']:g} s lift; CPU {doc['cpu']} ({doc['cpu_cores']} "
             f"cores)", "", f"| combinations | {warp} wall s | MuJoCo C wall s | MuJoCo C "
             "speed-up | verdicts equal | successes (warp / C) |", "|---|---|---|---|---|---|"]
    auto = [r for r in doc["rows"] if "auto" in r]
    for r in doc["rows"]:
        lines.append(f"| {r['n_combinations']} | {r[warp]['wall_s']:.2f} | "
                     f"{r['mujoco']['wall_s']:.2f} | {r['mujoco_speedup']:.2f} | "
                     f"{100 * r['verdicts_equal']:.1f} % | {r[warp]['counts']['success']} / "
                     f"{r['mujoco']['counts']['success']} |")
    if auto:
        lines += ["", f"| combinations | auto wall s (GPU + MuJoCo C tail) | speed-up over {warp} "
                      f"| verdicts equal to {warp} |", "|---|---|---|---|"]
        lines += [f"| {r['n_combinations']} | {r['auto']['wall_s']:.2f} | "
                  f"{r['auto_speedup']:.2f} | {100 * r['auto_verdicts_equal']:.1f} % |"
                  for r in auto]
    if doc["rows"]:
        lines += ["", f"{warp} device: {doc['rows'][0][warp]['device']}"]
    with open(os.path.join(out, "e2e_crossover.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
