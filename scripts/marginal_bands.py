"""Which marginal bands hold the verdicts a changed model flips: model_check's runs read back.

    python scripts/marginal_bands.py MODEL_CHECK_OUT [MORE_OUT ...] [--pairs A:B ...]
        [--json OUT.json]

Each MODEL_CHECK_OUT is a ``scripts/model_check.py --out`` folder (``PART/VARIANT/results.json``).
For every pair of runs of the same grasps (default: ``default`` against every other variant but
``baseline`` and ``plate``, which change the model on purpose) the verdicts that differ are the
ones a small change flipped. For each candidate set of bands (``physics/marginal.py``: a success
within a tilt or drop band of its threshold, a tilt or fall crossing it slower than a speed band)
the script counts the grasps either run flags marginal, the flipped verdicts that are flagged in
either run, and the agreement of the verdicts neither run flags. Prints a table, best first
(most flips held for the fewest flagged); ``--json`` writes every figure.
"""

from __future__ import annotations

import argparse
import glob
import itertools
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from wiregrasp_batch.physics.codes import Verdict  # noqa: E402
from wiregrasp_batch.physics.marginal import Bands, marginal  # noqa: E402

GRID = {"tilt_deg": (0.5, 1.0, 2.0, 3.0), "slip_mm": (0.5, 1.0, 2.0),
        "spin_deg_s": (5.0, 10.0, 30.0, 60.0), "drop_mm_s": (5.0, 10.0, 30.0)}
LABELS = {v.label: int(v) for v in Verdict}


def load_runs(folders) -> dict:
    """{(part, variant): results.json document} of model_check folders."""
    runs = {}
    for folder in folders:
        for path in glob.glob(os.path.join(folder, "*", "*", "results.json")):
            variant = os.path.basename(os.path.dirname(path))
            part = os.path.basename(os.path.dirname(os.path.dirname(path)))
            with open(path) as f:
                runs[(part, variant)] = json.load(f)
    return runs


def arrays(doc: dict) -> dict:
    """A run's combinations as arrays keyed by their contour indices."""
    rows = {tuple(c["indices"]): c for c in doc["combinations"] if c.get("indices")}
    sim = doc["params"]["sim"]

    def col(name, keys, scale=1.0):
        return np.array([np.nan if rows[k].get(name) is None else rows[k][name] * scale
                         for k in keys], float)

    keys = sorted(rows)
    return {"keys": keys, "code": np.array([LABELS[rows[k]["verdict"]] for k in keys]),
            "tilt": col("max_tilt_deg", keys, math.pi / 180),
            "slip": col("max_slip_mm", keys, 1e-3),
            "spin": col("fail_spin_deg_s", keys, math.pi / 180),
            "drop": col("fail_drop_mm_s", keys, 1e-3),
            "picked": np.array([bool(rows[k].get("picked_up")) for k in keys]),
            "tilt_thr": math.radians(sim["tilt_threshold_deg"]),
            "fall_thr": sim["fall_threshold_mm"] * 1e-3}


def flags(a: dict, bands: Bands) -> np.ndarray:
    """Which of a run's grasps are marginal at ``bands``."""
    f, _ = marginal(a["code"], a["tilt"], a["slip"], np.nan_to_num(a["spin"], nan=np.inf),
                    np.nan_to_num(a["drop"], nan=np.inf), np.where(a["picked"], 1.0, -1.0),
                    a["tilt_thr"], a["fall_thr"], bands)
    return f


def score(pairs, bands: Bands) -> dict:
    """Over all pairs: grasps, flagged (in either run), flips, flips flagged, agreement of the
    unflagged."""
    n = flagged = flips = held = same = sure = 0
    for a, b in pairs:
        common = sorted(set(a["keys"]) & set(b["keys"]))
        ia = [a["keys"].index(k) for k in common]
        ib = [b["keys"].index(k) for k in common]
        fa, fb = flags(a, bands)[ia], flags(b, bands)[ib]
        diff = a["code"][ia] != b["code"][ib]
        either = fa | fb
        n += len(common)
        flagged += int(either.sum())
        flips += int(diff.sum())
        held += int((diff & either).sum())
        sure += int((~either).sum())
        same += int((~either & ~diff).sum())
    return {"grasps": n, "flagged": flagged, "flagged_share": flagged / n if n else None,
            "flips": flips, "flips_held": held,
            "equal_not_marginal": same / sure if sure else None}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--pairs", nargs="*", default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    runs = load_runs(a.folders)
    parts = sorted({p for p, _ in runs})
    if a.pairs is None:
        names = sorted({v for _, v in runs} - {"default", "baseline", "plate"})
        wanted = [("default", v) for v in names]
    else:
        wanted = [tuple(p.split(":", 1)) for p in a.pairs]
    pairs = [(arrays(runs[(p, x)]), arrays(runs[(p, y)])) for p in parts for x, y in wanted
             if (p, x) in runs and (p, y) in runs]
    rows = []
    for t, s, w, d in itertools.product(*GRID.values()):
        bands = Bands(math.radians(t), s * 1e-3, math.radians(w), d * 1e-3)
        rows.append({"tilt_deg": t, "slip_mm": s, "spin_deg_s": w, "drop_mm_s": d,
                     **score(pairs, bands)})
    rows.sort(key=lambda r: (-r["flips_held"], r["flagged"]))
    names = ", ".join(f"{x}:{y}" for x, y in wanted)
    print(f"{len(pairs)} pairs of runs over {len(parts)} parts ({names})")
    print("tilt deg | slip mm | spin deg/s | drop mm/s | flagged | flips held | equal, unflagged")
    for r in rows[:15]:
        print(f"{r['tilt_deg']:8g} | {r['slip_mm']:7g} | {r['spin_deg_s']:10g} | "
              f"{r['drop_mm_s']:9g} | {100 * r['flagged_share']:6.1f} % | "
              f"{r['flips_held']:4d} of {r['flips']:4d} | "
              f"{100 * (r['equal_not_marginal'] or 0):.2f} %")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"pairs": [f"{x}:{y}" for x, y in wanted], "parts": parts, "rows": rows},
                      f, indent=1)


if __name__ == "__main__":
    main()
