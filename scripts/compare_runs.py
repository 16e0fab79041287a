"""Compare two `run` outputs of the same part (same combinations, e.g. two parameter settings):
how many verdicts are equal, which successes flip, and how far the successes' metrics move.

    python scripts/compare_runs.py RUN_A RUN_B [--json OUT.json]

RUN_A and RUN_B are `run --out` folders (their combinations.csv). Prints one line; with --json
also writes the numbers. For example, the solver-iterations check of docs/performance.md:

    for it in 20 8; do python -m wiregrasp_batch run \
        scenes/parts/trimesh__octagonal_pocket.stl --out /tmp/it$it \
        --max-combinations 200 --backend mujoco --solver-iterations $it; done
    python scripts/compare_runs.py /tmp/it20 /tmp/it8
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from collections import Counter

import numpy as np

METRICS = ("max_tilt_deg", "max_slip_mm", "max_penetration_mm")


def load(run_dir: str) -> dict:
    """{combination indices: row} of a run's combinations.csv."""
    with open(os.path.join(run_dir, "combinations.csv"), newline="") as f:
        return {r["indices"]: r for r in csv.DictReader(f)}


def compare(a: dict, b: dict) -> dict:
    """Agreement of two runs over the combinations both validated."""
    keys = [k for k in a if k in b]
    both = [k for k in keys if a[k]["verdict"] == b[k]["verdict"] == "success"]
    out = {"n": len(keys),
           "verdicts_equal": float(np.mean([a[k]["verdict"] == b[k]["verdict"] for k in keys])),
           "counts_a": dict(Counter(a[k]["verdict"] for k in keys)),
           "counts_b": dict(Counter(b[k]["verdict"] for k in keys)),
           "success_flips": sum((a[k]["verdict"] == "success") != (b[k]["verdict"] == "success")
                                for k in keys),
           "successes_in_both": len(both)}
    for m in METRICS:
        if both:
            d = np.abs([float(a[k][m]) - float(b[k][m]) for k in both])
            out[m + "_abs_diff"] = {"median": float(np.median(d)),
                                    "p90": float(np.percentile(d, 90)), "max": float(d.max())}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_a")
    ap.add_argument("run_b")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    r = compare(load(a.run_a), load(a.run_b))
    diffs = "; ".join(f"{m} |diff| median {r[m + '_abs_diff']['median']:.4f}, max "
                      f"{r[m + '_abs_diff']['max']:.4f}" for m in METRICS if m + "_abs_diff" in r)
    print(f"{r['n']} combinations: {100 * r['verdicts_equal']:.1f} % verdicts equal, "
          f"{r['success_flips']} success verdicts flipped, {r['successes_in_both']} successes "
          f"in both ({r['counts_a']} / {r['counts_b']}); {diffs}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"run_a": a.run_a, "run_b": a.run_b, **r}, f, indent=1)


if __name__ == "__main__":
    main()
