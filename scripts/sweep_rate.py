"""The sweep row of scripts/gpu_bench.sh: the rates of its sweeps (each OUT/sweep.json) side by
side, cold and warm, and over all their configurations together.

    python scripts/sweep_rate.py DIR

DIR holds PHASE/CONFIG/ sweep folders (gpu_bench.sh: cold/parts, cold/angle_block_flat,
warm/parts, warm/angle_block_flat: the shipped parts at the defaults and angle_block laid flat,
first with an empty decomposition cache, then with the same cache again). Writes
DIR/sweep_rate.json and prints a Markdown table. A phase's total adds its sweeps up as if
they were one sweep run after the other: parts done over the walls added, grasps over the
validations' seconds added, the validating worker's seconds over the walls. A sweep killed before
its end (a time limit) left the figures of the parts it stored: its row says "unfinished".

Exit status 0, or 1 where a sweep left no sweep.json (it failed) or none ran.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

PHASES = ("cold", "warm")

ADDED = ("wall_seconds", "parts_done", "parts_failed", "parts_skipped", "grasps",
         "trial_lifts", "validate_seconds", "rank_seconds", "busy_seconds", "prepare_seconds",
         "decompose_seconds", "parts_decomposed")


def total(docs: list) -> dict:
    """The sweeps ``docs`` (sweep.json documents) as one: their counts and seconds added, the
    rates made again from those."""
    t = {k: sum(d.get(k) or 0 for d in docs) for k in ADDED}
    wall, val = t["wall_seconds"], t["validate_seconds"]
    both = val + t["rank_seconds"]
    t["parts_per_hour"] = 3600.0 * t["parts_done"] / wall if wall else None
    t["grasps_per_s"] = t["grasps"] / val if val else None
    t["lifts_per_s"] = (t["grasps"] + t["trial_lifts"]) / both if both else None
    t["validating_share"] = both / wall if wall else None
    t["busy_share"] = t["busy_seconds"] / wall if wall else None
    return t


def collect(folder: str) -> tuple:
    """({phase: {"configs": {config: sweep.json}, "total": total}}, configs missing one)."""
    doc, missing = {}, []
    for phase in PHASES:
        where = os.path.join(folder, phase)
        if not os.path.isdir(where):
            continue
        configs = {}
        for config in sorted(os.listdir(where)):
            path = os.path.join(where, config, "sweep.json")
            if not os.path.isdir(os.path.join(where, config)):
                continue
            try:
                with open(path) as f:
                    configs[config] = json.load(f)
            except (OSError, ValueError):
                missing.append(f"{phase}/{config}")
        doc[phase] = {"configs": configs, "total": total(list(configs.values()))}
    return doc, missing


def _cell(x, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def to_markdown(doc: dict) -> str:
    """The table: a row per phase and configuration, then each phase's total."""
    head = ("| phase | sweep | parts done | failed | wall s | parts/h | grasps | grasps/s | "
            "trial lifts | lifts/s | validating | busy | decomposed |")
    lines = [head, "|" + " --- |" * (head.count("|") - 1)]
    for phase, p in doc.items():
        rows = [*p["configs"].items(), ("total", p["total"])]
        for name, r in rows:
            if name != "total" and r.get("finished_at") is None:
                name += " (unfinished)"
            lines.append(
                f"| {phase} | {name} | {r.get('parts_done')} | {r.get('parts_failed')} | "
                f"{_cell(r.get('wall_seconds'), '.1f')} | "
                f"{_cell(r.get('parts_per_hour'), '.1f')} | {r.get('grasps')} | "
                f"{_cell(r.get('grasps_per_s'), '.0f')} | {r.get('trial_lifts')} | "
                f"{_cell(r.get('lifts_per_s'), '.0f')} | "
                f"{_cell(r.get('validating_share'), '.0%')} | "
                f"{_cell(r.get('busy_share'), '.0%')} | {r.get('parts_decomposed')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", metavar="DIR")
    a = ap.parse_args(argv)
    doc, missing = collect(a.folder)
    out = {"phases": doc, "missing": missing}
    with open(os.path.join(a.folder, "sweep_rate.json"), "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")
    print(to_markdown(doc))
    for m in missing:
        print(f"error: {os.path.join(a.folder, m)}: no sweep.json (the sweep failed)",
              file=sys.stderr)
    if not doc:
        print(f"error: {a.folder}: no sweep here ({', '.join(PHASES)}: none)", file=sys.stderr)
    print(f"wrote {os.path.join(a.folder, 'sweep_rate.json')}")
    return 1 if missing or not doc else 0


if __name__ == "__main__":
    sys.exit(main())
