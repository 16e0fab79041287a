"""What several test files share: the command line run in this process and its one error
line, the 40 x 40 x 10 mm box whose physics answers are known (its part, its three known
grasps, its scene), and the Warp verdict kernels run over given part states."""

from __future__ import annotations

import numpy as np
import pytest
import shapes

# The box: outline offset = wire radius 0.4 mm + clearance 1.1 mm; hooks on the offset sides.
OFFSET = 1.5e-3
H = 0.020 + OFFSET
# 23 mm of lift (the hooks speeding up over 20 ms): enough to tell the verdicts apart
SHORT = dict(lift_s=0.3, settle_s=0.05, lift_ramp_s=0.02)
SHORT_ARGS = ["--lift-s", "0.3", "--settle-s", "0.05", "--lift-ramp-s", "0.02"]  # the same


def run_cli(capsys, *args):
    """``cli.main(args)`` in this process. Returns (exit code, stdout, stderr)."""
    from wiregrasp_batch.cli import main

    try:
        code = main([str(a) for a in args])
    except SystemExit as e:  # argparse: --help, usage errors
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def assert_error_line(code, err, path, message=None):
    """Exit status 2 and stderr exactly one line ``error: <path>: <message>``, no traceback.
    ``message``: the whole message (None: any non-empty one). Returns the message."""
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    head = f"error: {path}: "
    assert lines[0].startswith(head), lines[0]
    said = lines[0][len(head):]
    assert said.strip() and "Traceback" not in err
    if message is not None:
        assert said == message
    return said


def write_box(folder, name="box.stl"):
    """The box as a binary STL (mm) in ``folder``. Returns its path (str)."""
    return shapes.write_binary_stl(folder / name, shapes.square(40.0, 10.0))


def box_part():
    """The box as a metric part, as printed."""
    from wiregrasp_batch.planning.part import make_part

    return make_part(shapes.square(40.0, 10.0), "mm", "as-is")


def known_grasps():
    """[inward at the side midpoints, all four on one side, tips pointing outward]: a success,
    a fall or tilt, a fall (the part is never picked up). HookPoses of 3 grasps."""
    from wiregrasp_batch.planning.hooks import HookPoses

    mid = np.array([[H, 0], [-H, 0], [0, H], [0, -H]])
    inward = np.array([np.pi, 0.0, -np.pi / 2, np.pi / 2])
    one_side = np.array([[-H, y] for y in (-0.015, -0.005, 0.005, 0.015)])
    xy = np.stack([mid, one_side, mid])
    yaw = np.stack([inward, np.zeros(4), inward + np.pi])
    return HookPoses(xy_m=xy, yaw_rad=yaw)


def known_placements():
    """The known grasps as given placements: (positions (3, 4, 2) m, unit directions (3, 4, 2))
    in the part frame, as GRASPS.json holds them."""
    g = known_grasps()
    return g.xy_m, np.stack([np.cos(g.yaw_rad), np.sin(g.yaw_rad)], axis=-1)


def box_scene(backend, bed="powder"):
    """(poses, config, MjModel, SceneInfo, VerdictParams) of the box and its known grasps, the
    box being its own single convex piece, with a short lift on ``backend`` from ``bed``."""
    from wiregrasp_batch.params import Config, SceneParams, SimParams
    from wiregrasp_batch.physics.scene import build_scene
    from wiregrasp_batch.physics.validate import verdict_params

    part, poses = box_part(), known_grasps()
    cfg = Config(scene=SceneParams(bed=bed), sim=SimParams(backend=backend, **SHORT))
    pieces = [(part.vertices, part.faces.astype(np.int32))]
    mjm, info, _ = build_scene(pieces, float(part.bounds_m[0, 2]), cfg.plan, cfg.scene, cfg.sim)
    return poses, cfg, mjm, info, verdict_params(cfg, info)


def loads(pos, weight_n=1.0):
    """A synthetic lift's vertical loads on the part, (k, n, 2) N, the bed's and the hooks':
    ``weight_n`` on the bed while the part is at its start height (within 1 um), on the hooks
    once it rose above it. ``pos`` (k, n, 3) m."""
    z = np.asarray(pos)[..., 2]
    on_bed = z - z[:, :1] < 1e-6
    return np.stack([np.where(on_bed, weight_n, 0.0), np.where(on_bed, 0.0, weight_n)], axis=-1)


def kernel_names(vp, nworld, nstep):
    """The arguments of the verdict kernels over ``nworld`` worlds by name
    (``lift_kernels.launch``): the part at qpos / qvel addresses 0, the world state
    (``world``) at its reset values (its wires at z = 0), no powder."""
    wp = pytest.importorskip("warp")
    pytest.importorskip("mujoco_warp")
    from wiregrasp_batch.physics import lift_kernels as lift
    from wiregrasp_batch.physics.warp_batch import rule_args, world_arrays

    return {**rule_args(vp, nstep), "part_qposadr": 0, "part_dofadr": 0,
            "qpos": wp.zeros((nworld, 7), dtype=float), "qvel": wp.zeros((nworld, 6), dtype=float),
            "time": wp.zeros(nworld, dtype=float), "overflow": wp.zeros(nworld, dtype=int),
            "bed_load": wp.zeros(nworld, dtype=float), "hook_load": wp.zeros(nworld, dtype=float),
            "powder_eq": -1,
            "eq_active": wp.zeros((nworld, 1), dtype=bool),
            "world": lift.world(world_arrays(nworld))}


def kernel_step(names, t, pos, quat, vel, load, overflow=None):
    """One step of the verdict kernel (``judge_step``) from the part's state after it: t (k,)
    s, pos (k, 3), quat (k, 4), vel (k, 6), the bed's and the hooks' loads on it (k, 2) N."""
    from wiregrasp_batch.physics import lift_kernels as lift

    k = len(pos)
    names["qpos"].assign(np.concatenate([pos, quat], axis=1).astype(np.float32))
    names["qvel"].assign(np.asarray(vel, np.float32))
    names["bed_load"].assign(np.asarray(load, np.float32)[:, 0].copy())
    names["hook_load"].assign(np.asarray(load, np.float32)[:, 1].copy())
    names["time"].assign(np.broadcast_to(np.asarray(t, np.float32), (k,)).copy())
    if overflow is not None:
        names["overflow"].assign(np.asarray(overflow, np.int32))
    lift.launch(lift.judge_step, k, names)


def world_state(w):
    """A ``lift_kernels.World`` (the kernels' per-world state, or per-grasp results) as host
    arrays, name -> (k, ...)."""
    from wiregrasp_batch.physics import lift_kernels as lift
    from wiregrasp_batch.physics import state

    return state.unpack({kind: getattr(w, m).numpy() for kind, m in lift.MEMBERS.items()})
