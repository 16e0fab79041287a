"""Trace one grasp step by step on MuJoCo C: the part's height and velocities against the
wires' rise, and every contact (bodies, geoms, distance), to see why a verdict came out.

    python scripts/trace_grasp.py PART.stl --indices 2 6 31 49 [--lift-s 0.3] [--every 4]
        [--from-s 0.1] [-- run options such as --orientation flat]

``--indices`` are a combination's four contour indices, as in `run`'s combinations.csv
(column ``indices``). Planning and scene use `run`'s defaults, or the `run` options given
after ``--``. Prints one line per ``--every`` steps from ``--from-s`` on: time s, part height
change mm, wire rise mm, part vertical velocity m/s, angular velocity rad/s, contacts.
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
    from wiregrasp_batch.cli import build_parser, config_from_args
    from wiregrasp_batch.physics.validate import verdict_params
    from wiregrasp_batch.physics.verdicts import wire_rise
    from wiregrasp_batch.planning.hooks import mocap_pose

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
    vp = verdict_params(config, info)
    d = mujoco.MjData(mjm)
    pos0, quat = mocap_pose(poses.xy_m, poses.yaw_rad, info.tip_z_m)
    d.mocap_pos[:], d.mocap_quat[:] = pos0[0], quat[0]
    qa, da, dt = info.part_qposadr, info.part_dofadr, float(mjm.opt.timestep)
    geom = lambda i: mujoco.mj_id2name(mjm, mujoco.mjtObj.mjOBJ_GEOM, i) or str(i)  # noqa: E731
    z0 = None
    for s in range(config.sim.nstep):
        d.mocap_pos[:, 2] = pos0[0][:, 2] + wire_rise(np.array([s * dt]), vp)[0]
        mujoco.mj_step(mjm, d)
        z0 = d.qpos[qa + 2] if z0 is None else z0
        if d.time + 1e-12 < a.from_s or s % a.every:
            continue
        cons = [f"{geom(k.geom1)}-{geom(k.geom2)} {k.dist * 1e3:.3f}mm"
                for k in d.contact[:d.ncon]]
        print(f"t {d.time:.4f} part dz {1e3 * (d.qpos[qa + 2] - z0):8.3f} mm  wire rise "
              f"{1e3 * wire_rise(np.array([d.time]), vp)[0]:7.3f} mm  vz {d.qvel[da + 2]:7.3f} "
              f"m/s  w {np.round(d.qvel[da + 3:da + 6], 3).tolist()} rad/s  contacts {cons}")


if __name__ == "__main__":
    main()
