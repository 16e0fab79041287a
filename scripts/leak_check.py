"""Memory over many parts: runs the sweep's per-part path (prepare + validate) on N generated
boxes in one process and prints host RSS (and free device memory on CUDA) after each part.

    python scripts/leak_check.py [N] [--backend cpu|cuda|mujoco]

A leak shows as growth that keeps going after the first few parts (kernel compiles, caches).
"""

import argparse
import os
import sys
import tempfile

here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(here, ".."))
sys.path.insert(0, os.path.join(here, "..", "tests"))

import shapes  # noqa: E402

from wiregrasp_batch.params import Config, SimParams  # noqa: E402
from wiregrasp_batch.sweep.driver import prepare_part, validate_prepared  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("n", type=int, nargs="?", default=30)
    ap.add_argument("--backend", default="cpu")
    ap.add_argument("--combinations", type=int, default=32)
    a = ap.parse_args()
    cfg = Config(sim=SimParams(backend=a.backend, lift_s=0.3, settle_s=0.05,
                               max_combinations=a.combinations))
    tmp = tempfile.mkdtemp(prefix="wg-leak-")
    series = []
    for k in range(a.n):
        path = shapes.write_binary_stl(os.path.join(tmp, f"box{k}.stl"),
                                       shapes.square(30.0 + 0.5 * k, 8.0 + 0.1 * k))
        out = os.path.join(tmp, f"out{k}")
        prep = prepare_part(path, cfg, os.path.join(tmp, "cache"), out)
        assert prep["error"] is None, prep["error"]
        row, _ = validate_prepared(prep, cfg, out, path, str(k), "h", "")
        free = None
        if a.backend == "cuda":
            import warp as wp

            free = wp.get_device("cuda:0").free_memory / 2**20
        series.append((k, rss_mb(), free))
        print(f"part {k:3d}: rss {series[-1][1]:8.1f} MB" +
              ("" if free is None else f", device free {free:10.1f} MB"), flush=True)
    mid = series[min(5, len(series) - 1)]
    last = series[-1]
    print(f"growth from part {mid[0]} to part {last[0]}: {last[1] - mid[1]:+.1f} MB host"
          + ("" if last[2] is None else f", {mid[2] - last[2]:+.1f} MB device"))


if __name__ == "__main__":
    main()
