"""How far the verdicts can be trusted: the same seeded grasps of each part under model variants.

    python scripts/model_check.py --parts PART.stl [PART.stl:flat ...] --out OUT
        [--grasps 256] [--lift-s 10] [--variants default full-lift half-dt double-iter warp-cpu]
        [--baseline PATH] [--pairs A:B ...] [-- run options]

Each variant is one `run` (MuJoCo C unless the variant says otherwise, no ranking) of the same
``--grasps`` seeded quadruples of every part (``PART:flat`` lays it flat), into
``OUT/<part>/<variant>/``; a finished one is not run again. Variants: ``default`` (the
options given after ``--``), ``full-lift`` (``--full-lift``: the early success rule checked),
``half-dt`` (half the timestep), ``double-iter`` (twice the solver iterations), ``warp-cpu``
(mujoco_warp on Warp's CPU device against MuJoCo C), ``plate`` (``--bed plate``: the part bare
on a plate instead of held by the powder), ``double-dt`` (twice the timestep), on a GPU
``cuda``, ``cuda-again`` (the same run once more: its run-to-run agreement), ``cuda-full-lift``
and ``cuda-deterministic``, and ``baseline``: ``default`` run by
another copy of the package (``--baseline``: the folder holding its ``wiregrasp_batch``, e.g. a
``git worktree`` of an older commit), for old-model-against-new tables. Writes
``OUT/model_check.json`` and ``OUT/model_check.md``: per part the verdict counts of each variant,
the pairs ``--pairs A:B`` compared the same way (e.g. ``cuda:cuda-again``),
the share of verdicts equal to ``default``'s (of all, and of those neither run flags
marginal), the share of marginal verdicts, the early successes that fail in the full lift, and
the successes' penetration into the wires.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

VARIANTS = {"default": [], "full-lift": ["--full-lift"], "half-dt": None, "double-iter": None,
            "warp-cpu": ["--backend", "cpu"], "plate": ["--bed", "plate"], "double-dt": None,
            "cuda": ["--backend", "cuda"], "cuda-again": ["--backend", "cuda"],
            "cuda-full-lift": ["--backend", "cuda", "--full-lift"],
            "cuda-deterministic": ["--backend", "cuda", "--deterministic"], "baseline": []}
VERDICTS = ("success", "fall", "tilt", "unstable")


def variant_args(name: str, extra: list) -> list:
    """The `run` options of a variant, after the common ones (``extra``: the user's)."""
    from wiregrasp_batch.params import SimParams

    def given(flag, default):
        return type(default)(extra[extra.index(flag) + 1]) if flag in extra else default

    if name in ("half-dt", "double-dt"):
        scale = 0.5 if name == "half-dt" else 2.0
        return ["--timestep-s", repr(scale * given("--timestep-s", SimParams().timestep_s))]
    if name == "double-iter":
        return ["--solver-iterations",
                str(2 * given("--solver-iterations", SimParams().solver_iterations))]
    return list(VARIANTS[name])


def run_variant(part: str, name: str, out: str, grasps: int, lift_s: float, extra: list,
                baseline: str | None) -> dict:
    """One variant's `run` of a part (skipped when its results.json exists). Returns the
    results.json document with ``wall_s`` added."""
    from wiregrasp_batch.commands import NO_GRASP_EXIT

    doc_path = os.path.join(out, "results.json")
    if not os.path.exists(doc_path):
        path, flat = (part[:-5], True) if part.endswith(":flat") else (part, False)
        cmd = [sys.executable, "-m", "wiregrasp_batch", "run", os.path.abspath(path), "--out",
               os.path.abspath(out), "--quiet",
               "--backend", "mujoco", "--trials", "0", "--max-combinations", str(grasps),
               "--lift-s", repr(lift_s), *(["--orientation", "flat"] if flat else []), *extra,
               *variant_args(name, extra)]
        env = dict(os.environ)
        root = baseline if name == "baseline" else os.path.dirname(os.path.dirname(
            os.path.abspath(__file__)))
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        t0 = time.perf_counter()
        r = subprocess.run(cmd, env=env, cwd=root, capture_output=True, text=True)
        if r.returncode not in (0, NO_GRASP_EXIT):  # none succeeded: results written all the same
            raise RuntimeError(f"{part} {name}: {r.stderr.strip().splitlines()[-1:]}")
        with open(os.path.join(out, "wall_s.txt"), "w") as f:
            f.write(repr(time.perf_counter() - t0))
    with open(doc_path) as f:
        doc = json.load(f)
    wall = os.path.join(out, "wall_s.txt")
    doc["wall_s"] = float(open(wall).read()) if os.path.exists(wall) else None
    return doc


def by_indices(doc: dict) -> dict:
    """{contour indices: combination} of a results.json."""
    return {tuple(c["indices"]): c for c in doc["combinations"]}


def counts(combos) -> list:
    """Verdict counts [success, fall, tilt, unstable]."""
    return [sum(c["verdict"] == v for c in combos) for v in VERDICTS]


def penetration(combos) -> dict | None:
    """Max and median wire penetration of the successes, mm."""
    pen = [c["max_penetration_mm"] for c in combos
           if c["verdict"] == "success" and c["max_penetration_mm"] is not None]
    if not pen:
        return None
    return {"max": float(np.max(pen)), "median": float(np.median(pen))}


def agreement(a: dict, b: dict) -> dict:
    """Two runs of the same grasps ({indices: combination}): the share of equal verdicts, of
    all and of those neither run flags marginal, and the verdicts that differ."""
    keys = [k for k in a if k in b]
    out = {"n": len(keys)}
    if not keys:
        return out
    out["equal"] = float(np.mean([a[k]["verdict"] == b[k]["verdict"] for k in keys]))
    sure = [k for k in keys if not a[k].get("marginal") and not b[k].get("marginal")]
    out["equal_not_marginal"] = (float(np.mean([a[k]["verdict"] == b[k]["verdict"]
                                                for k in sure])) if sure else None)
    out["changed"] = [_change(k, a[k], b[k]) for k in keys if a[k]["verdict"] != b[k]["verdict"]]
    return out


def compare_pairs(docs: dict, pairs) -> dict:
    """``{"A:B": agreement}`` of the variant pairs both run."""
    return {f"{x}:{y}": agreement(by_indices(docs[x]), by_indices(docs[y]))
            for x, y in pairs if x in docs and y in docs}


def compare_part(docs: dict, lift_s: float) -> dict:
    """A part's variants against ``default``: counts, share of equal verdicts, early successes
    failing in the full lift, penetration, wall times."""
    ref = by_indices(docs["default"])
    out = {"grasps": len(ref), "variants": {}}
    for name, doc in docs.items():
        combos = by_indices(doc)
        keys = [k for k in ref if k in combos]
        row = {"counts": counts(combos.values()), "penetration_mm": penetration(combos.values()),
               "wall_s": doc.get("wall_s"), "backend": doc["summary"].get("backend"),
               "marginal": _share(c.get("marginal") for c in combos.values())}
        if name != "default" and keys:
            same = agreement(ref, combos)
            row.update({n: same[n] for n in ("equal", "equal_not_marginal", "changed")})
        if name == "full-lift":
            early = [k for k in keys if ref[k]["verdict"] == "success"
                     and ref[k]["t_decided_s"] is not None
                     and ref[k]["t_decided_s"] < lift_s - 1e-6]
            row["early_successes"] = len(early)
            row["early_successes_failing"] = sum(combos[k]["verdict"] != "success"
                                                 for k in early)
        out["variants"][name] = row
    return out


def _share(flags):
    """Share of True among the flags that are not None (None if none is known)."""
    known = [bool(f) for f in flags if f is not None]
    return float(np.mean(known)) if known else None


def _change(key, a: dict, b: dict) -> dict:
    """A verdict that differs between two runs: each side's verdict, margins and speeds."""
    def side(c):
        return {n: c.get(n) for n in ("verdict", "marginal", "max_tilt_deg", "max_slip_mm",
                                       "fail_spin_deg_s", "fail_drop_mm_s", "t_fail_s",
                                       "picked_up", "pickup_height_mm")}

    return {"indices": list(key), "default": side(a), "variant": side(b)}


def _fmt_counts(c):
    return "/".join(str(x) for x in c)


def _fmt_pen(p):
    return "-" if p is None else f"{p['max']:.4f} / {p['median']:.4f}"


def to_markdown(doc: dict) -> str:
    """The tables of ``model_check.json``."""
    names = doc["variants"]
    lines = [f"{doc['grasps']} seeded grasps per part, {doc['lift_s']:g} s lift, MuJoCo C unless "
             f"the variant says otherwise; counts are success/fall/tilt/unstable; penetration "
             f"is the successes' deepest into a wire, max / median, mm.", ""]
    head = (["part"] + [f"{n}" for n in names] + [f"{n} equal" for n in names if n != "default"]
            + ["marginal " + " / ".join(names)])
    lines += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for part, r in doc["parts"].items():
        v = r["variants"]
        cells = [part] + [_fmt_counts(v[n]["counts"]) for n in names]
        cells += [f"{100 * v[n]['equal']:.1f} %" + (
            "" if v[n].get("equal_not_marginal") is None
            else f" ({100 * v[n]['equal_not_marginal']:.1f} % not marginal)")
            for n in names if n != "default"]
        cells.append(" / ".join("-" if v[n].get("marginal") is None
                                else f"{100 * v[n]['marginal']:.1f} %" for n in names))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| part | " + " | ".join(f"{n} penetration" for n in names)
              + " | early successes failing in the full lift | wall s " + " / ".join(names)
              + " |", "|" + " --- |" * (len(names) + 3)]
    for part, r in doc["parts"].items():
        v = r["variants"]
        fl = v.get("full-lift", {})
        early = (f"{fl['early_successes_failing']} of {fl['early_successes']}"
                 if "early_successes" in fl else "-")
        walls = " / ".join("-" if v[n]["wall_s"] is None else f"{v[n]['wall_s']:.1f}"
                           for n in names)
        lines.append("| " + " | ".join([part] + [_fmt_pen(v[n]["penetration_mm"]) for n in names]
                                       + [early, walls]) + " |")
    pairs = sorted({p for r in doc["parts"].values() for p in r.get("pairs", {})})
    if pairs:
        lines += ["", "| part | " + " | ".join(f"{p} equal (not marginal)" for p in pairs)
                  + " |", "|" + " --- |" * (len(pairs) + 1)]
        for part, r in doc["parts"].items():
            cells = []
            for p in pairs:
                g = r.get("pairs", {}).get(p)
                if not g or "equal" not in g:
                    cells.append("-")
                    continue
                sure = g["equal_not_marginal"]
                cells.append(f"{100 * g['equal']:.1f} %"
                             + ("" if sure is None else f" ({100 * sure:.1f} %)"))
            lines.append("| " + " | ".join([part] + cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", nargs="+", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--grasps", type=int, default=256)
    ap.add_argument("--lift-s", type=float, default=10.0)
    ap.add_argument("--variants", nargs="+", default=["default", "full-lift", "half-dt",
                                                      "double-iter"], choices=list(VARIANTS))
    ap.add_argument("--baseline", default=None, help="folder holding the baseline's package")
    ap.add_argument("--pairs", nargs="*", default=[], help="variant pairs A:B to compare too")
    a = ap.parse_args(argv)
    pairs = [tuple(p.split(":", 1)) for p in a.pairs]
    names = ["default"] + [n for n in a.variants if n != "default"]
    if "baseline" in names and not a.baseline:
        ap.error("--variants baseline needs --baseline PATH")
    doc = {"grasps": a.grasps, "lift_s": a.lift_s, "variants": names, "options": extra,
           "parts": {}}
    for part in a.parts:
        label = os.path.basename(part)
        docs = {n: run_variant(part, n, os.path.join(a.out, label, n), a.grasps, a.lift_s,
                               extra, a.baseline) for n in names}
        doc["parts"][label] = compare_part(docs, a.lift_s)
        doc["parts"][label]["pairs"] = compare_pairs(docs, pairs)
        with open(os.path.join(a.out, "model_check.json"), "w") as f:
            json.dump(doc, f, indent=1)
        with open(os.path.join(a.out, "model_check.md"), "w") as f:
            f.write(to_markdown(doc))
        print(f"{label}: " + "; ".join(
            f"{n} {_fmt_counts(r['counts'])}" + (f" ({100 * r['equal']:.1f} % equal)"
                                                 if "equal" in r else "")
            for n, r in doc["parts"][label]["variants"].items()), flush=True)


if __name__ == "__main__":
    main()
