"""What a physics model costs per step: world-steps/s of variants side by side, in one run.

    python scripts/model_cost.py --part PART.stl --sizes 16384 [--nstep 1001]
        [--mujoco-nstep 200] [--repeat 3] [--baseline PATH]
        [--variant NAME="--run-option value ..."] [--json OUT.json]

Each variant is `bench`'s throughput rows (the part's seeded grasps tiled to each of
``--sizes`` worlds, ``--nstep`` Warp steps from rest, ``--mujoco-nstep`` MuJoCo C steps on up
to 4096 of them) for the scene that `run` with the variant's options builds: ``default`` (no
options), every ``--variant``, and ``baseline``: the default scene of another copy of the
package (``--baseline``: the folder holding its ``wiregrasp_batch``, e.g. a `git worktree` of an
older commit). Each variant runs in a process of its own, the variants taking turns
``--repeat`` times, so that a machine's drift falls on all of them; printed per variant: the
median world-steps/s of each backend and size and its ratio to ``default``'s, per second of wall
time and per second of the process's CPU time (all its threads: on a machine shared with other
jobs the CPU-time rate is the steadier one; the Warp row's includes its allocation and graph
capture).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def measure(part: str, sizes, nstep: int, mujoco_nstep: int, run_args) -> dict:
    """One variant's throughput rows, in this process (the package on ``sys.path``)."""
    from wiregrasp_batch import bench
    from wiregrasp_batch.cli import build_parser
    from wiregrasp_batch.options import config_from_args

    a = build_parser().parse_args(["run", part, "--out", os.devnull, *run_args])
    config = config_from_args(a)
    from wiregrasp_batch.physics.types import Lift

    prep, mjm, info, _ = bench.prepare_part(part, None, config)
    lift = Lift.of(config, mjm, info)
    dev, bufs, sizes, _ = bench._warp_setup(lift, prep.poses, config, sizes, nstep)
    rows = []
    for n in sizes:
        xy, yaw = bench._tile(prep.poses, n)
        row = {"nworld": int(n)}
        for key, fn, args in (("warp", bench._warp_row, (dev, bufs, nstep)),
                              ("mujoco", bench._mujoco_row, (mujoco_nstep,))):
            c0 = time.process_time()
            row.update(fn(lift, xy, yaw, *args))
            cpu = time.process_time() - c0
            steps = n * (nstep - 1) if key == "warp" else row["mujoco_nworld"] * mujoco_nstep
            row[f"{key}_cpu_s"] = cpu  # CPU time of all the process's threads: load-proof
            row[f"{key}_world_steps_per_cpu_s"] = steps / cpu
        rows.append(row)
    return {"rows": rows, "nq": int(mjm.nq), "nv": int(mjm.nv)}


def run_worker(root: str, part: str, a, run_args) -> dict:
    """:func:`measure` in a child process importing the package under ``root``."""
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--part",
           os.path.abspath(part), "--sizes", *map(str, a.sizes), "--nstep", str(a.nstep),
           "--mujoco-nstep", str(a.mujoco_nstep), "--", *run_args]
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run(cmd, env=env, cwd=root, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip()[-2000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def summarise(runs: dict) -> dict:
    """Median world-steps/s per variant, backend and size, and the ratio to ``default``."""
    out = {}
    for name, reps in runs.items():
        rows = {}
        for rep in reps:
            for row in rep["rows"]:
                for key in ("warp_world_steps_per_s", "mujoco_world_steps_per_s",
                            "warp_world_steps_per_cpu_s", "mujoco_world_steps_per_cpu_s"):
                    if row.get(key):
                        rows.setdefault((key, row["nworld"]), []).append(row[key])
        out[name] = {"nv": reps[0]["nv"],
                     "median": {f"{k}@{n}": float(np.median(v)) for (k, n), v in rows.items()},
                     "all": {f"{k}@{n}": v for (k, n), v in rows.items()}}
    ref = out["default"]["median"]
    for r in out.values():
        r["ratio_to_default"] = {k: v / ref[k] for k, v in r["median"].items() if ref.get(k)}
    return out


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", required=True)
    ap.add_argument("--sizes", type=int, nargs="+", required=True)
    ap.add_argument("--nstep", type=int, default=1001)
    ap.add_argument("--mujoco-nstep", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--baseline", default=None)
    ap.add_argument("--variant", action="append", default=[], metavar='NAME="OPTIONS"')
    ap.add_argument("--json", default=None)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(measure(a.part, a.sizes, a.nstep, a.mujoco_nstep, extra)))
        return
    variants = [("default", ROOT, [])]
    for v in a.variant:
        name, _, opts = v.partition("=")
        variants.append((name, ROOT, opts.split()))
    if a.baseline:
        variants.append(("baseline", os.path.abspath(a.baseline), []))
    runs = {name: [] for name, _, _ in variants}
    for _ in range(a.repeat):
        for name, root, opts in variants:
            runs[name].append(run_worker(root, a.part, a, opts))
            print(f"{name}: " + ", ".join(
                f"{r['nworld']} worlds: Warp {r.get('warp_world_steps_per_s') or 0:.3g}, MuJoCo "
                f"C {r.get('mujoco_world_steps_per_s') or 0:.3g}" for r in runs[name][-1]["rows"]),
                flush=True)
    doc = {"part": a.part, "sizes": a.sizes, "nstep": a.nstep, "mujoco_nstep": a.mujoco_nstep,
           "repeat": a.repeat, "variants": {n: o for n, _, o in variants},
           "results": summarise(runs)}
    for name, r in doc["results"].items():
        print(f"{name} (nv {r['nv']}): " + ", ".join(
            f"{k} {v:.3g} ({r['ratio_to_default'].get(k, float('nan')):.3f}x)"
            for k, v in r["median"].items()))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(doc, f, indent=1)


if __name__ == "__main__":
    main()
