"""The world a part is lifted from: the powder holds a part in its printed pose until the tips
carry it, a fall is measured from the pick-up, and a part never picked up is a fall. Parts
whose answers are known, each its own exact convex pieces, lifted on MuJoCo C (and the release
on Warp's CPU device against it)."""

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from wiregrasp_batch.params import Config, SceneParams, SimParams  # noqa: E402
from wiregrasp_batch.physics import backends  # noqa: E402
from wiregrasp_batch.physics.codes import Verdict  # noqa: E402
from wiregrasp_batch.physics.mujoco_c import run_mujoco  # noqa: E402
from wiregrasp_batch.physics.scene import build_scene  # noqa: E402
from wiregrasp_batch.physics.types import Lift  # noqa: E402
from wiregrasp_batch.planning.hooks import HookPoses  # noqa: E402

SUCCESS, FALL, TILT = Verdict.SUCCESS, Verdict.FALL, Verdict.TILT
OFFSET_MM = 1.5  # the hooks' wire axis outside the outline (wire radius + clearance)
# 0.4 s: settled 0.05 s, the hooks speeding up over 20 ms, then 33 mm up
LIFT = dict(backend="mujoco", settle_s=0.05, lift_s=0.4, lift_ramp_s=0.02)


def hull(points_mm):
    """The convex hull of points (mm) as one piece (vertices m, faces), outward faces."""
    from scipy.spatial import ConvexHull

    p = np.asarray(points_mm, np.float64) * 1e-3
    h = ConvexHull(p)
    faces = h.simplices.copy()
    centre = p[h.vertices].mean(axis=0)
    for f in faces:  # each face's normal away from the centre
        a, b, c = p[f]
        if np.dot(np.cross(b - a, c - a), a - centre) < 0:
            f[[1, 2]] = f[[2, 1]]
    return p, faces.astype(np.int32)


def block(x0, x1, y0, y1, z0, z1):
    """An axis-aligned box as one piece, mm."""
    return hull([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)])


def overhung_plate():
    """A 40 x 40 x 10 mm plate on a narrow 6 mm rib along one end, 3 mm high: its centre of
    mass lies 17 mm beyond the rib, so on a bare plane it tips onto its far edge (5 degrees)."""
    return [block(0, 6, -20, 20, 0, 3), block(0, 40, -20, 20, 3, 13)]


def chamfered_box(chamfer=8.0, side=40.0, height=20.0):
    """A box whose bottom edges are cut at 45 degrees, ``chamfer`` mm each way."""
    h, c = side / 2, side / 2 - chamfer
    pts = [[sx * h, sy * h, z] for sx in (-1, 1) for sy in (-1, 1) for z in (chamfer, height)]
    pts += [[sx * c, sy * c, 0.0] for sx in (-1, 1) for sy in (-1, 1)]
    return [hull(pts)]


def filleted_box(radius=5.0, side=40.0, height=20.0, n=12):
    """A box whose bottom edges are rounded with ``radius`` mm."""
    h = side / 2
    pts = [[sx * h, sy * h, height] for sx in (-1, 1) for sy in (-1, 1)]
    for a in np.linspace(0.0, np.pi / 2, n):
        inset, z = radius * (1 - np.sin(a)), radius * (1 - np.cos(a))
        pts += [[sx * (h - inset), sy * (h - inset), z] for sx in (-1, 1) for sy in (-1, 1)]
    return [hull(pts)]


def torus(major=35.0, tube=15.0, segments=24, n=16):
    """A ring of tube radius ``tube`` mm around a circle of ``major`` mm, as the hulls of its
    tube's consecutive cross-sections (true on the sections, at multiples of 15 degrees)."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    out = []
    for k in range(segments):
        pts = []
        for th in (2 * np.pi * k / segments, 2 * np.pi * (k + 1) / segments):
            r = major + tube * np.cos(t)
            pts += np.stack([r * np.cos(th), r * np.sin(th), tube + tube * np.sin(t)], 1).tolist()
        out.append(hull(pts))
    return out


def inward(xy_mm):
    """Hooks at ``xy_mm`` (4, 2) with their tips towards the part's centre line through the
    origin, as HookPoses of one grasp (m)."""
    xy = np.asarray(xy_mm, np.float64) * 1e-3
    return HookPoses(xy_m=xy[None], yaw_rad=np.arctan2(-xy[:, 1], -xy[:, 0])[None])


def sides(half_mm):
    """Hooks on the four side midpoints of a square of half-width ``half_mm``."""
    d = half_mm + OFFSET_MM
    return inward([[d, 0], [-d, 0], [0, d], [0, -d]])


def lift(pieces, poses, bed="powder", **sim):
    """(BatchResult, physics.types.Lift, Config) of the grasps ``poses`` on the part
    ``pieces``, lifted from ``bed`` on MuJoCo C."""
    cfg = Config(scene=SceneParams(bed=bed), sim=SimParams(**{**LIFT, **sim}))
    z_min = min(float(v[:, 2].min()) for v, _ in pieces)
    mjm, info, _ = build_scene(pieces, z_min, cfg.plan, cfg.scene, cfg.sim)
    setup = Lift.of(cfg, mjm, info)
    res = run_mujoco(setup, poses.xy_m, poses.yaw_rad, cfg.sim.nstep, nthread=2)
    return res, setup, cfg


def test_the_pick_up_reference_is_the_parts_weight_at_each_trials_density():
    """A 40 x 40 x 10 mm box at 4500 kg/m^3: the bed carries its weight at rest (on a plate),
    with the powder's carrier (a thousandth of the part's mass) in powder; a trial's density
    scales the part's share alone."""
    from wiregrasp_batch.physics.variations import WorldVariation, rest_loads

    pieces = [block(-20, 20, -20, 20, 0, 10)]
    cfg = Config()
    for bed, carrier_share in (("plate", 0.0), ("powder", 1e-3)):
        scene = SceneParams(bed=bed)
        mjm, info, _ = build_scene(pieces, 0.0, cfg.plan, scene, cfg.sim)
        # the mesh's vertices are float32: its volume to 1e-6
        weight = -mjm.opt.gravity[2] * scene.density_kg_m3 * 40e-3 * 40e-3 * 10e-3
        assert info.carrier_weight_n == pytest.approx(carrier_share * weight, rel=1e-6, abs=1e-9)
        assert info.rest_load_n == pytest.approx((1 + carrier_share) * weight, rel=1e-6)
        assert np.array_equal(rest_loads(info, None, 2), [info.rest_load_n] * 2)
        scale = np.array([0.85, 1.0, 1.15])
        trials = WorldVariation(friction=np.ones(3), density_scale=scale,
                                com_shift_m=np.zeros((3, 3)), tip_dz_m=np.zeros((3, 4)))
        assert np.allclose(rest_loads(info, trials, 3),
                           scale * weight + carrier_share * weight, rtol=1e-6)


def test_the_powder_holds_a_part_that_tips_on_a_bare_plate():
    """The overhung plate: on a bare plate it tips while settling (every world then settles on
    its own, with a note); in powder it stays where it was printed."""
    pieces = overhung_plate()
    poses = inward([[30, 21.5], [30, -21.5], [10, 21.5], [10, -21.5]])
    moved = {}
    for bed in ("plate", "powder"):
        cfg = Config(scene=SceneParams(bed=bed), sim=SimParams(**LIFT))
        mjm, info, _ = build_scene(pieces, 0.0, cfg.plan, cfg.scene, cfg.sim)
        notes = []
        two = HookPoses(np.repeat(poses.xy_m, 2, axis=0), np.repeat(poses.yaw_rad, 2, axis=0))
        live = backends.settle_once(Lift.of(cfg, mjm, info), two, cfg.sim, "mujoco", None, notes)
        moved[bed] = (live, notes)
    live, notes = moved["plate"]
    assert live is None and notes[0].startswith("on the plate the part does not rest as placed")
    assert "--orientation flat" in notes[0] and "every world settles on its own" in notes[0]
    live, notes = moved["powder"]
    assert live is not None and not notes
    q = live.qpos[0, 3:7]
    assert np.linalg.norm(live.qpos[0, :2]) < 1e-6 and abs(live.qpos[0, 2]) < 1e-6
    assert 2 * math.degrees(math.acos(min(1.0, abs(q[0])))) < 0.01


def test_a_part_held_by_the_powder_is_lifted_level_by_hooks_that_balance_it():
    """The overhung plate in powder, hooks under the plate on either side of its centre of
    mass: picked up level and carried, a success, released from the powder at the pick-up;
    from a bare plate the same hooks find it tipped onto its far edge, and its tilt is
    measured from there."""
    pieces = overhung_plate()
    poses = inward([[30, 21.5], [30, -21.5], [10, 21.5], [10, -21.5]])
    res, *_ = lift(pieces, poses)
    assert res.code.tolist() == [SUCCESS]
    assert math.degrees(res.max_tilt_rad[0]) < 1.0 and res.max_slip_m[0] < 1e-3
    # the tips meet the plate's underside 3 mm above the rib, after the tip gap
    assert res.pickup_height_m[0] == pytest.approx(3.5e-3, abs=0.3e-3)
    assert res.t_pickup_s[0] > LIFT["settle_s"]


@pytest.mark.parametrize("shape, pickup_mm", [
    ("chamfer 3 mm", (0.4, 1.0)), ("fillet 5 mm", (0.5, 1.5)), ("chamfer 10 mm", (6.5, 8.0)),
    ("torus", (5.5, 7.5))])
def test_a_part_whose_tips_rise_before_they_meet_it_is_carried_not_fallen(shape, pickup_mm):
    """Chamfered and filleted boxes and a ring: the tips rise some millimetres before they
    meet the curved or cut underside (``pickup_height``, up to 7 mm, past the fall threshold
    for the 10 mm chamfer and the ring), then carry the part: a success whose drop since the
    pick-up stays under 1 mm."""
    pieces, half = {"chamfer 3 mm": (chamfered_box(3.0), 20.0),
                    "fillet 5 mm": (filleted_box(5.0), 20.0),
                    "chamfer 10 mm": (chamfered_box(10.0), 20.0),
                    "torus": (torus(), 50.0)}[shape]
    res, *_ = lift(pieces, sides(half))
    assert res.code.tolist() == [SUCCESS], (res.code, res.t_fail_s)
    lo, hi = pickup_mm
    assert lo * 1e-3 < res.pickup_height_m[0] < hi * 1e-3
    assert res.max_slip_m[0] < 1e-3


def test_a_part_the_tips_never_reach_is_never_picked_up():
    """The box with its tips turned outwards: the hooks rise past its height, the tip gap, the
    tip's thickness and the fall threshold without the part leaving the bed: a fall, never
    picked up, at the hooks' speed."""
    pieces = [block(-20, 20, -20, 20, 0, 10)]
    poses = sides(20.0)
    poses = HookPoses(poses.xy_m, poses.yaw_rad + np.pi)
    res, setup, cfg = lift(pieces, poses)
    rules = setup.rules
    assert res.code.tolist() == [FALL] and res.t_pickup_s[0] == -1.0
    rise = (res.t_fail_s[0] - cfg.sim.settle_s) * 0.1  # at the lift speed after a short ramp
    assert rules.never_m == pytest.approx(10e-3 + 0.5e-3 + 0.8e-3 + 5e-3)
    assert abs(rise - rules.never_m) < 2e-3
    assert res.fail_drop_m_s[0] == pytest.approx(0.1, rel=1e-3)


def test_the_release_comes_at_the_step_after_the_pick_up_on_both_backends():
    """The overhung plate in powder lifted by one hook under its rib end and three far out:
    the rib tip takes the load first, alone. MuJoCo C releases the part within a rollout at
    the step after its pick-up (rolling that rollout out again), as Warp does every step: the
    two agree on the pick-up and on the verdict that follows it, to a step."""
    pytest.importorskip("mujoco_warp")
    from wiregrasp_batch.physics.scene import buffer_sizes
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    pieces = overhung_plate()
    poses = HookPoses(*(np.concatenate([a, b]) for a, b in zip(
        (inward([[-1.5, 0], [41.5, 0], [20, 21.5], [20, -21.5]]).xy_m,
         inward([[-1.5, 0], [41.5, 0], [20, 21.5], [20, -21.5]]).yaw_rad),
        (inward([[30, 21.5], [30, -21.5], [10, 21.5], [10, -21.5]]).xy_m,
         inward([[30, 21.5], [30, -21.5], [10, 21.5], [10, -21.5]]).yaw_rad), strict=True)))
    c, setup, cfg = lift(pieces, poses)
    b = WarpBatch(setup, poses.xy_m, poses.yaw_rad, "cpu", buffer_sizes(setup.info, cfg.sim))
    w = b.run(cfg.sim.nstep)
    dt = cfg.sim.timestep_s
    assert (c.t_pickup_s > 0).all() and np.allclose(w.t_pickup_s, c.t_pickup_s, atol=dt * 1.01)
    assert w.code.tolist() == c.code.tolist()
    failed = c.code != SUCCESS
    assert np.allclose(w.t_fail_s[failed], c.t_fail_s[failed], atol=2 * dt + 1e-6)
