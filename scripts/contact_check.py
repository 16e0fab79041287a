"""How quiet a part's contacts are: at rest on the bed, and carried by the tips (MuJoCo C).

    python scripts/contact_check.py PART.stl [PART.stl:flat ...] [--grasps 3] [--rest-s 1]
        [--lift-s 0.8] [--json OUT.json] [-- run options]

Per part (``PART:flat`` lays it flat), with the scene `run` builds from the options after
``--``, each lift traced every step (``physics/trace.py``):

* **rest**: the part on the bed for ``--rest-s`` (the hooks 5 mm lower than a lift starts them,
  touching nothing): after its first 0.2 s, how far it moves (mm) and turns (degrees), how often
  the number of bed contacts changes, and the largest step-to-step change of its angular
  velocity (rad/s).
* **carry**: ``--grasps`` seeded quadruples lifted for ``--lift-s``: from 0.2 s after the hooks
  start rising, how often the number of part-wire contacts changes, the largest step-to-step
  change of the angular velocity, how far the part drifts relative to the hooks (mm) and how
  deep it sits in the tips (the deepest part-wire contact, median over the records, um).

One line per part and a JSON document with every number.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _turned_deg(q) -> float:
    return float(np.degrees(2 * np.arccos(np.clip(np.abs(q @ q[0]), 0, 1))).max())


def check_part(part: str, n_grasps: int, rest_s: float, lift_s: float, extra: list) -> dict:
    """The rest and carry figures of one part (see the module docstring)."""
    import wiregrasp_batch as wg
    from wiregrasp_batch.cli import build_parser
    from wiregrasp_batch.options import config_from_args
    from wiregrasp_batch.physics.scene import build_scene
    from wiregrasp_batch.physics.trace import trace_mujoco
    from wiregrasp_batch.physics.types import Lift

    path, flat = (part[:-5], True) if part.endswith(":flat") else (part, False)
    args = ["run", path, "--out", os.devnull, "--backend", "mujoco", "--lift-s", repr(lift_s),
            "--max-combinations", str(n_grasps), *(["--orientation", "flat"] if flat else []),
            *extra]
    config = config_from_args(build_parser().parse_args(args))
    prep = wg.prepare(path, config)
    mjm, info, _ = build_scene(prep.pieces, float(prep.part.bounds_m[0, 2]), config.plan,
                               config.scene, config.sim)
    lift = Lift.of(config, mjm, info)
    dt = config.sim.timestep_s
    xy, yaw = prep.poses.xy_m, prep.poses.yaw_rad
    # rest: the verdict parameters' settle is irrelevant, the hooks never move during it
    resting = Lift.of(dataclass_replace(config, settle_s=rest_s + 1.0, lift_s=rest_s + 1.1),
                      mjm, info)
    tr = trace_mujoco(resting, xy[0], yaw[0], int(round(rest_s / dt)), tip_z=info.tip_z_m - 5e-3)
    m = tr.t >= 0.2
    n = np.array([len(c["dist"]) for c in tr.contacts])[m]
    rest = {"moved_mm": float(np.linalg.norm(tr.pos[m] - tr.pos[m][0], axis=1).max() * 1e3),
            "turned_deg": _turned_deg(tr.quat[m]), "contacts": [int(n.min()), int(n.max())],
            "contact_changes": int(np.count_nonzero(np.diff(n))),
            "max_spin_jump_rad_s": float(np.abs(np.diff(tr.vel[m, 3:], axis=0)).max())}
    carry = []
    wires = np.asarray(info.wire_geoms)
    for g in range(len(xy)):
        tr = trace_mujoco(lift, xy[g], yaw[g], config.sim.nstep)
        m = tr.t >= lift.motion.settle_s + 0.2
        n = np.array([int(np.isin(c["geom"], wires).any(axis=1).sum())
                      for c in tr.contacts])[m]
        depth = [-c["dist"][np.isin(c["geom"], wires).any(axis=1)].min(initial=np.inf)
                 for c in np.asarray(tr.contacts, dtype=object)[m]]
        rel = tr.pos[m] - np.c_[np.zeros((m.sum(), 2)), tr.hook_z[m].mean(axis=1)]
        carry.append({"rise_mm": float((tr.pos[-1, 2] - tr.pos[0, 2]) * 1e3),
                      "contacts": [int(n.min()), int(n.max())],
                      "contact_changes": int(np.count_nonzero(np.diff(n))),
                      "max_spin_jump_rad_s": float(np.abs(np.diff(tr.vel[m, 3:], axis=0)).max()),
                      "drift_mm": float(np.linalg.norm(rel - rel[0], axis=1).max() * 1e3),
                      "tip_depth_um": float(np.median(depth) * 1e6),
                      "turned_deg": _turned_deg(tr.quat[m])})
    return {"part": os.path.basename(part), "pieces": len(prep.pieces), "rest": rest,
            "carry": carry}


def dataclass_replace(config, **sim):
    """``config`` with some ``SimParams`` fields replaced."""
    import dataclasses

    return dataclasses.replace(config, sim=dataclasses.replace(config.sim, **sim))


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("parts", nargs="+")
    ap.add_argument("--grasps", type=int, default=3)
    ap.add_argument("--rest-s", type=float, default=1.0)
    ap.add_argument("--lift-s", type=float, default=0.8)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    doc = {"options": extra, "grasps": a.grasps, "rest_s": a.rest_s, "lift_s": a.lift_s,
           "parts": []}
    for part in a.parts:
        r = check_part(part, a.grasps, a.rest_s, a.lift_s, extra)
        doc["parts"].append(r)
        c = r["carry"]
        print(f"{r['part']}: rest moved {r['rest']['moved_mm']:.4f} mm, turned "
              f"{r['rest']['turned_deg']:.4f} deg, {r['rest']['contact_changes']} contact "
              f"changes, spin jumps <= {r['rest']['max_spin_jump_rad_s']:.3g} rad/s; carried: "
              f"{sum(x['contact_changes'] for x in c)} contact changes, spin jumps <= "
              f"{max(x['max_spin_jump_rad_s'] for x in c):.3g} rad/s, drift <= "
              f"{max(x['drift_mm'] for x in c):.4f} mm, tips "
              f"{max(x['tip_depth_um'] for x in c):.3g} um deep", flush=True)
        if a.json:
            with open(a.json, "w") as f:
                json.dump(doc, f, indent=1)
    return doc


if __name__ == "__main__":
    main()
