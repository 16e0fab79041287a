"""What several test files share: the command line run in this process and its one error
line, the 40 x 40 x 10 mm box whose physics answers are known (its part, its three known
grasps, its scene), and the Warp verdict kernel run over given part states."""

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
    """(poses, config, physics.types.Lift) of the box and its known grasps, the box being its
    own single convex piece, with a short lift on ``backend`` from ``bed``."""
    from wiregrasp_batch.params import Config, SceneParams, SimParams
    from wiregrasp_batch.physics.scene import build_scene
    from wiregrasp_batch.physics.types import Lift

    part, poses = box_part(), known_grasps()
    cfg = Config(scene=SceneParams(bed=bed), sim=SimParams(backend=backend, **SHORT))
    pieces = [(part.vertices, part.faces.astype(np.int32))]
    mjm, info, _ = build_scene(pieces, float(part.bounds_m[0, 2]), cfg.plan, cfg.scene, cfg.sim)
    return poses, cfg, Lift.of(cfg, mjm, info)


def loads(pos, weight_n=1.0):
    """A synthetic lift's vertical loads on the part, (k, n, 2) N, the bed's and the hooks':
    ``weight_n`` on the bed while the part is at its start height (within 1 um), on the hooks
    once it rose above it. ``pos`` (k, n, 3) m."""
    z = np.asarray(pos)[..., 2]
    on_bed = z - z[:, :1] < 1e-6
    return np.stack([np.where(on_bed, weight_n, 0.0), np.where(on_bed, 0.0, weight_n)], axis=-1)


class KernelWorlds:
    """The verdict kernel (``judge_step``) over ``nworld`` worlds of given part states: the
    part at qpos / qvel addresses 0, the world state at its reset values (its wires at
    z = 0), no powder, a lift of ``nstep`` steps of ``motion`` judged by ``rules``.

    Attributes
    ----------
    data : lift_kernels.Data
        The arrays the kernel reads and writes (time, qpos, qvel, overflow, bed_load,
        hook_load, eq_active).
    world : lift_kernels.World
        The per-world state.
    """

    def __init__(self, motion, rules, nworld: int, nstep: int):
        wp = pytest.importorskip("warp")
        pytest.importorskip("mujoco_warp")
        from wiregrasp_batch.physics import drive_warp
        from wiregrasp_batch.physics import lift_kernels as kernels
        from wiregrasp_batch.physics.warp_batch import world_arrays

        self.wp, self.kernels, self.nworld = wp, kernels, nworld
        self.part = kernels.Part()
        self.part.qposadr = self.part.dofadr = 0
        self.part.powder_eq, self.part.bed_geom = -1, 0
        self.motion = drive_warp.lift_motion(motion)
        self.rules = kernels.verdict_rules(rules, 8)
        self.run = kernels.Run()
        self.run.nstep = nstep
        d = kernels.Data()
        d.time = wp.zeros(nworld, dtype=float)
        d.qpos = wp.zeros((nworld, 7), dtype=float)
        d.qvel = wp.zeros((nworld, 6), dtype=float)
        d.overflow = wp.zeros(nworld, dtype=int)
        d.bed_load = wp.zeros(nworld, dtype=float)
        d.hook_load = wp.zeros(nworld, dtype=float)
        d.eq_active = wp.zeros((nworld, 1), dtype=bool)
        self.data = d
        self.arrays = world_arrays(nworld)
        self.world = kernels.world(self.arrays)

    def step(self, t, pos, quat, vel, load, overflow=None):
        """One step of ``judge_step`` from the part's state after it: t (k,) s, pos (k, 3),
        quat (k, 4), vel (k, 6), the bed's and the hooks' loads on it (k, 2) N, mujoco_warp's
        overflow bits (k,)."""
        k, d = len(pos), self.data
        d.qpos.assign(np.concatenate([pos, quat], axis=1).astype(np.float32))
        d.qvel.assign(np.asarray(vel, np.float32))
        d.bed_load.assign(np.asarray(load, np.float32)[:, 0].copy())
        d.hook_load.assign(np.asarray(load, np.float32)[:, 1].copy())
        d.time.assign(np.broadcast_to(np.asarray(t, np.float32), (k,)).copy())
        if overflow is not None:
            d.overflow.assign(np.asarray(overflow, np.int32))
        self.wp.launch(self.kernels.judge_step, dim=k,
                       inputs=[self.part, self.motion, self.rules, self.run, d, self.world],
                       outputs=[d, self.world])

    def state(self) -> dict:
        """The per-world state, name -> (k, ...) host array."""
        return world_state(self.world)


def world_state(w):
    """A ``lift_kernels.World`` (the kernels' per-world state, or per-grasp results) as host
    arrays, name -> (k, ...)."""
    from wiregrasp_batch.physics import lift_kernels as kernels
    from wiregrasp_batch.physics import state

    return state.unpack({kind: getattr(w, m).numpy() for kind, m in kernels.MEMBERS.items()})
