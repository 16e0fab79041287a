"""Trace one grasp step by step on MuJoCo C: the part's height and velocities against the
wires' rise, and every contact (bodies, geoms, distance), to see why a verdict came out.

    python scripts/trace_grasp.py PART.stl --indices 2 6 31 49 [--lift-s 0.3] [--every 4]
        [--from-s 0.1] [-- run options such as --orientation flat]

``--indices`` are a combination's four contour indices, as in `run`'s combinations.csv
(column ``indices``). Planning and scene use `run`'s defaults, or the `run` options given
after ``--``. Prints one line per ``--every`` steps from ``--from-s`` on: time s, part height
change mm, the hooks' rise (mm) and speed, part vertical velocity m/s, angular velocity rad/s,
contacts (geoms, distance, normal force; those within the contact gap that do not touch too).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part")
    ap.add_argument("--indices", type=int, nargs=4, required=True)
    ap.add_argument("--lift-s", type=float, default=0.3)
    ap.add_argument("--every", type=int, default=4, help="print every N steps")
    ap.add_argument("--from-s", type=float, default=0.0, help="print from this time on")
    a = ap.parse_args(argv)

    import mujoco

    import wiregrasp_batch as wg
    from wiregrasp_batch.cli import build_parser
    from wiregrasp_batch.options import config_from_args
    from wiregrasp_batch.physics.trace import trace_mujoco
    from wiregrasp_batch.physics.types import Lift

    ra = build_parser().parse_args(["run", a.part, "--out", os.devnull, "--backend", "mujoco",
                                    "--lift-s", str(a.lift_s), *extra])
    config = config_from_args(ra)
    _, plan = wg.plan(a.part, config)
    c = plan.candidates
    placements = (c.xy_m[np.array([a.indices])], c.dir_xy[np.array([a.indices])])
    prep = wg.prepare(a.part, config, placements=placements)
    v = wg.validate(prep, config)
    poses = v.poses
    r = v.result
    print(f"verdict {wg.Verdict(int(r.code[0])).label} at {r.t_fail_s[0]:.4f} s; hooks (mm): "
          f"{np.round(poses.xy_m[0] * 1e3, 1).tolist()}")
    mjm, info = v.mjm, v.info
    tr = trace_mujoco(Lift.of(config, mjm, info), poses.xy_m[0], poses.yaw_rad[0],
                      config.sim.nstep, every=a.every)
    geom = lambda i: mujoco.mj_id2name(mjm, mujoco.mjtObj.mjOBJ_GEOM, i) or str(i)  # noqa: E731
    z0 = tr.pos[0, 2]
    for k in np.flatnonzero(tr.t + 1e-12 >= a.from_s):
        c = tr.contacts[k]
        cons = [f"{geom(g1)}-{geom(g2)} {d * 1e3:.3f}mm {f[0]:.3g}N"
                for (g1, g2), d, f in zip(c["geom"], c["dist"], c["force"], strict=True)]
        hz, hv = (round(float(x), 3) + 0.0 for x in (1e3 * tr.hook_z[k].mean(),
                                                      tr.hook_vz[k].mean()))  # no -0.000
        print(f"t {tr.t[k]:.4f} part dz {1e3 * (tr.pos[k, 2] - z0):8.3f} mm  hooks "
              f"{hz:7.3f} mm at {hv:.3f} m/s  vz "
              f"{tr.vel[k, 2]:7.3f} m/s  w {np.round(tr.vel[k, 3:6], 3).tolist()} rad/s  "
              f"contacts {cons}")

if __name__ == "__main__":
    main()
