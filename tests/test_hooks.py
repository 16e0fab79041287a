"""The hooks' drive and the contacts on the 40 x 40 x 10 mm box, on MuJoCo C and Warp's CPU device:
hooks that move with their velocity carry a part without dragging it, and resting and carried
contacts stay quiet. MuJoCo C is traced every step; Warp CPU every few steps (its eager steps
are slow), over a shorter lift."""

import math

import numpy as np
import pytest
from helpers import H, box_part
from scipy.spatial import ConvexHull

pytest.importorskip("mujoco")

from wiregrasp_batch.params import Config, SceneParams, SimParams  # noqa: E402
from wiregrasp_batch.physics.scene import build_scene  # noqa: E402
from wiregrasp_batch.physics.trace import trace_mujoco, trace_warp  # noqa: E402
from wiregrasp_batch.physics.types import Lift  # noqa: E402
from wiregrasp_batch.physics.variations import WorldVariation  # noqa: E402
from wiregrasp_batch.physics.verdicts import lean_yaw  # noqa: E402

INWARD = np.array([np.pi, 0.0, -np.pi / 2, np.pi / 2])
MID = np.array([[H, 0.0], [-H, 0.0], [0.0, H], [0.0, -H]])  # each side's midpoint
PINWHEEL = np.array([[H, 0.01], [-H, -0.01], [-0.01, H], [0.01, -H]])  # 10 mm off it
# A ranking trial's errors: the part yawed -2.3 degrees in the bed, unequal tip gaps (mm).
YAW = math.radians(-2.3)
GAPS_MM = np.array([0.23, 0.78, 0.34, 0.89])
SETTLE_S = 0.05
# Traced lift: 1 s on MuJoCo C, 0.55 s on Warp CPU; Warp records every RECORD steps.
LIFT_S = {"mujoco": 1.05, "cpu": 0.6}
RECORD = {"mujoco": 1, "cpu": 50}


def yawed(xy, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return xy @ np.array([[c, s], [-s, c]])


def scene(pieces=None, z_min=None, bed="powder", **sim):
    part = box_part()
    pieces = pieces or [(part.vertices, part.faces.astype(np.int32))]
    z_min = float(part.bounds_m[0, 2]) if z_min is None else z_min
    cfg = Config(scene=SceneParams(bed=bed),
                 sim=SimParams(**{"backend": "mujoco", "settle_s": SETTLE_S, **sim}))
    mjm, info, _ = build_scene(pieces, z_min, cfg.plan, cfg.scene, cfg.sim)
    return cfg, mjm, info, Lift.of(cfg, mjm, info)


def trace(backend, lift, nstep, xy, yaw, tip_dz=None):
    """Traces of grasps (k, 4, 2) / (k, 4), each with its tips' start heights changed by
    ``tip_dz`` (k, 4) m."""
    k = len(xy)
    mjm, info = lift.mjm, lift.info
    tip_dz = np.zeros((k, 4)) if tip_dz is None else np.asarray(tip_dz)
    if backend == "mujoco":
        return [trace_mujoco(lift, xy[i], yaw[i], nstep, tip_z=info.tip_z_m + tip_dz[i])
                for i in range(k)]
    var = None
    if tip_dz.any():  # per-world tips (a variation also sets the part-wire friction: the scene's)
        friction = float(mjm.geom_friction[info.wire_geoms[0], 0])
        var = WorldVariation(np.full(k, friction), np.ones(k), np.zeros((k, 3)), tip_dz)
    return trace_warp(lift, xy, yaw, nstep, every=RECORD["cpu"], variation=var)


def wire_contacts(tr, info, acting=True):
    """Per record: the part-wire contacts, those that act (touching) or all those found
    (within the contact gap), as (dist, force) arrays."""
    wires = np.asarray(info.wire_geoms)
    out = []
    for c in tr.contacts:
        sel = np.isin(c["geom"], wires).any(axis=1) & ((c["dist"] < 0) | (not acting))
        out.append((c["dist"][sel], c["force"][sel]))
    return out


@pytest.fixture(scope="module", params=["mujoco", "cpu"])
def carried(request):
    """The box lifted level on its side midpoints, and on the pinwheel with a trial's yaw
    and unequal tip gaps (it rides tilted about 1.25 degrees)."""
    backend = request.param
    if backend == "cpu":
        pytest.importorskip("mujoco_warp")
    cfg, mjm, info, lift = scene(lift_s=LIFT_S[backend])
    xy = np.stack([MID, yawed(PINWHEEL, YAW)])
    yaw = np.stack([INWARD, INWARD + YAW])
    tip_dz = np.stack([np.zeros(4), (0.5 - GAPS_MM) * 1e-3])
    return backend, info, lift.motion, trace(backend, lift, cfg.sim.nstep, xy, yaw, tip_dz)


RAMP_S = SimParams().lift_ramp_s  # the hooks reach the lift speed this long after starting


def carry(tr, after_s=0.1):
    """Records from ``after_s`` after the hooks reach the lift speed (the tips reached the part
    20-40 ms after the hooks started, and the pick-up has died out) to the end."""
    return tr.t >= SETTLE_S + RAMP_S + after_s


def test_the_hooks_move_with_their_velocity(carried):
    """The slide joints follow the rise and carry its speed: the contact solver sees the tips
    moving (a mocap hook has zero velocity there)."""
    _, _, motion, traces = carried
    for tr in traces:
        dt = motion.timestep_s
        cruise = tr.t > SETTLE_S + motion.lift_ramp_s + dt
        assert np.allclose(tr.hook_z, motion.rise(tr.t)[:, None], atol=1e-6)
        # each record: the velocity of the step just taken (speeding up, then the lift speed)
        assert np.allclose(tr.hook_vz, motion.step_speed(tr.t - dt)[:, None], atol=1e-5)
        assert np.allclose(tr.hook_vz[cruise], motion.lift_speed_m_s, rtol=1e-4)


def test_a_carried_box_rides_the_hooks_without_drifting(carried):
    """Level and tilted, the box stays where the tips hold it: its position relative to the
    hooks drifts less than 0.05 mm, it sinks less than 5 um into the tips, and the tilted one
    leans (its tips' gaps differ) without turning about the vertical."""
    _, info, _, traces = carried
    for i, tr in enumerate(traces):
        m = carry(tr)
        rel = tr.pos[m] - np.c_[np.zeros((m.sum(), 2)), tr.hook_z[m].mean(axis=1)]
        assert np.linalg.norm(rel - rel[0], axis=1).max() < 0.05e-3
        depth = [-d.min() for d, _ in np.asarray(wire_contacts(tr, info), dtype=object)[m]
                 if len(d)]
        assert len(depth) == m.sum() and max(depth) < 5e-6
        lean, yaw = lean_yaw(tr.quat[m][-1], tr.quat[0])
        if i == 1:
            assert math.radians(0.8) < lean < math.radians(2.0)
        assert yaw < math.radians(0.1)


def test_carried_contacts_are_quiet(carried):
    """No on/off cycling while carried: the part-wire contacts found are the same number at
    every record (MuJoCo C), and the part's angular velocity neither jumps from step to step
    (MuJoCo C, traced every step) nor rises above a trickle. (Which of them act may change
    where a tip touches with no load: the tilted box settles onto its fourth tip.)"""
    backend, info, motion, traces = carried
    for tr in traces:
        m = carry(tr, 0.15)
        found = wire_contacts(tr, info, acting=False)
        n = [len(d) for d, _ in np.asarray(found, dtype=object)[m]]
        assert min(n) > 0
        spin = np.linalg.norm(tr.vel[m, 3:], axis=1)
        if backend == "mujoco":
            assert min(n) == max(n)
            assert spin.max() < 0.005
            assert np.abs(np.diff(tr.vel[m, 3:], axis=0)).max() < 0.005
        else:
            # float32 resolves heights to 4 nm at 5 cm: the tilted box's fourth tip, carrying
            # 1.5 % of its weight about 10 nm deep, creeps out to zero depth, stops acting and
            # is landed on again, turning the box at 0.02 rad/s for a step (traced); no contact
            # comes and goes beside it, and the earlier settings' kicks reached 6 rad/s
            assert max(n) - min(n) <= 1 and spin.max() < 0.05


# A short rise whose top comes inside the traced lift: 20 mm, speeding up 0.05-0.15 s, braking
# 0.25-0.35 s.
RAMP_LIFT = dict(lift_s=0.45, lift_height_mm=20.0, lift_ramp_s=0.1)


def tip_contact_records(tr, info):
    """Per record: whether a tip or wire acts on the part (a contact within it)."""
    return np.array([len(d) > 0 for d, _ in wire_contacts(tr, info)])


@pytest.mark.parametrize("backend", ["mujoco", "cpu"])
def test_the_hooks_brake_to_rest_and_the_box_stays_on_its_tips(backend):
    """At the top the hooks slow at a constant 1 m/s^2 (0.1 s from 0.1 m/s) to rest at the lift
    height, each step's velocity the mean of the rise over it; the box, decelerated at a tenth
    of gravity, stays on its tips through the stop and the hold: its height relative to the
    hooks changes less than 0.02 mm and a tip touches it at every record."""
    if backend == "cpu":
        pytest.importorskip("mujoco_warp")
    cfg, mjm, info, lift = scene(**RAMP_LIFT)
    motion = lift.motion
    assert motion.top_s == pytest.approx(SETTLE_S + 0.3)
    dt = cfg.sim.timestep_s
    tr = trace(backend, lift, cfg.sim.nstep, MID[None], INWARD[None])[0]
    assert np.allclose(tr.hook_z, motion.rise(tr.t)[:, None], atol=1e-6)
    assert tr.hook_z[-1] == pytest.approx(np.full(4, 0.02), abs=1e-6)
    # the velocity of the step just taken, through the brake to rest
    assert np.allclose(tr.hook_vz, motion.step_speed(tr.t - dt)[:, None], atol=1e-5)
    braking = (tr.t > motion.top_s - 0.1 + dt) & (tr.t < motion.top_s)
    assert 0.0 < tr.hook_vz[braking].min() < tr.hook_vz[braking].max() < motion.lift_speed_m_s
    m = carry(tr)
    rel = tr.pos[m, 2] - tr.hook_z[m].mean(axis=1)
    assert np.abs(rel - rel[0]).max() < 0.02e-3
    assert tip_contact_records(tr, info)[m].all()


def test_hooks_that_stop_dead_throw_the_box_off_its_tips():
    """With ``lift_ramp_s`` 0 the hooks stop within one step (200 m/s^2): the box, still moving
    up at the lift speed, leaves the tips and flies up (v^2 / 2 g = 0.5 mm ballistic) before
    it lands back; the jolt the braking takes out of every verdict."""
    cfg, mjm, info, lift = scene(**{**RAMP_LIFT, "lift_ramp_s": 0.0})
    tr = trace("mujoco", lift, cfg.sim.nstep, MID[None], INWARD[None])[0]
    m = carry(tr)
    rel = tr.pos[m, 2] - tr.hook_z[m].mean(axis=1)
    assert (rel - rel[0]).max() > 0.3e-3
    assert not tip_contact_records(tr, info)[m].all()


@pytest.mark.parametrize("backend", ["mujoco", "cpu"])
def test_a_wire_the_part_leans_on_sees_no_friction_while_both_rise(backend):
    """The rig tilted 3 degrees towards hook 0, whose wire stands 0.05 mm off the box's side,
    the tips nearly frictionless (0.02) and the wire not (0.8): the box slides onto the wire
    and rides up leaning on it. The wire takes the sideways load (m g sin 3 deg) in its normal,
    and, wire and box rising together, its friction stays under 2 % of what it could give;
    mocap hooks drag the box along the wire at the lift speed, with friction saturated (kicks
    of several newtons that throw the box off the wire)."""
    if backend == "cpu":
        pytest.importorskip("mujoco_warp")
    cfg, mjm, info, lift = scene(lift_s=LIFT_S[backend])
    tilt = math.radians(3.0)
    mjm.opt.gravity[:] = (9.81 * math.sin(tilt), 0.0, -9.81 * math.cos(tilt))
    mjm.geom_friction[:, 0] = 0.02
    wire0 = info.wire_geoms[0]
    mjm.geom_friction[wire0, 0] = 0.8
    xy = MID.copy()
    xy[0, 0] = 0.020 + info.wire_radius_m + 0.05e-3
    tr = trace(backend, lift, cfg.sim.nstep, xy[None], INWARD[None])[0]
    load = float(mjm.body_subtreemass[info.part_body]) * 9.81 * math.sin(tilt)
    m = carry(tr, 0.2)  # the friction that helped pick the box up has relaxed
    normal, friction = [], []
    for c in np.asarray(tr.contacts, dtype=object)[m]:
        sel = (c["geom"] == wire0).any(axis=1) & (c["dist"] < 0)
        normal.append(c["force"][sel, 0].sum())
        friction.append(np.linalg.norm(c["force"][sel, 1:], axis=1).sum())
    assert np.ptp(tr.pos[m, 0]) < 2e-6  # it stays against the wire: never kicked off
    if backend == "mujoco":
        assert 0.8 * load < min(normal) and max(normal) < 1.2 * load
        assert max(friction) < 0.02 * 0.8 * load
    else:  # float32 resolves these 50 nm deep contacts coarsely: the box jitters on its tips
        assert min(normal) > 0 and 0.5 * load < np.median(normal) < 2.0 * load
        assert np.median(friction) < 0.8 * np.median(normal)


def rough_box():
    """The box as one convex piece whose bottom face carries, like CoACD's hulls, 40 more
    vertices (along its edges and inside) up to 2 um below it: a face of near-equal vertices.
    Returns (vertices (k, 3) m, faces, lowest z)."""
    rng = np.random.default_rng(0)
    corners = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02)
                        for z in (0.0, 0.01)])
    t = np.linspace(-0.018, 0.018, 7)
    edges = [(a, -0.02) for a in t] + [(a, 0.02) for a in t] + [(-0.02, a) for a in t] + [
        (0.02, a) for a in t]
    inner = [tuple(p) for p in rng.uniform(-0.018, 0.018, (12, 2))]
    extra = np.array([[x, y, -rng.uniform(0.0, 2e-6)] for x, y in edges + inner])
    v = np.vstack([corners, extra])
    hull = ConvexHull(v)
    keep = np.unique(hull.simplices)
    index = np.full(len(v), -1)
    index[keep] = np.arange(len(keep))
    return v[keep], index[hull.simplices].astype(np.int32), float(v[:, 2].min())


@pytest.mark.parametrize("backend", ["mujoco", "cpu"])
def test_a_part_resting_on_the_bed_stays_put(backend):
    """The rough box rests bare on a plate, the hooks far below it: after landing it moves
    less than 0.01 mm and turns less than 0.01 degree, its bed contacts neither come nor go,
    and its angular velocity does not jump (its hull's near-coplanar vertices are merged, its
    contacts found within the contact gap)."""
    if backend == "cpu":
        pytest.importorskip("mujoco_warp")
    v, f, z_min = rough_box()
    rest_s = 1.0 if backend == "mujoco" else 0.5
    cfg, mjm, info, lift = scene([(v, f)], z_min, bed="plate", lift_s=rest_s + 0.1,
                               settle_s=rest_s + 0.05)
    nstep = int(round(rest_s / cfg.sim.timestep_s))
    tip_dz = np.full((1, 4), -5e-3)  # the tips 5 mm lower than they start a lift
    tr = trace(backend, lift, nstep, MID[None], INWARD[None], tip_dz)[0]
    m = tr.t >= 0.05
    p, q = tr.pos[m], tr.quat[m]
    assert np.linalg.norm(p - p[0], axis=1).max() < 0.01e-3
    assert np.degrees(2 * np.arccos(np.clip(np.abs(q @ q[0]), 0, 1))).max() < 0.01
    n = [len(c["dist"]) for c in np.asarray(tr.contacts, dtype=object)[m]]
    assert min(n) == max(n) >= 4
    if backend == "mujoco":
        assert np.abs(np.diff(tr.vel[m, 3:], axis=0)).max() < 0.005


def test_without_hull_merging_and_contact_gap_the_resting_contacts_chatter():
    """What the two are for, on MuJoCo C: the same rough box with ``hull_tolerance_mm`` and
    ``contact_gap_mm`` 0, bare on a plate, loses and finds its bed contacts over and over,
    kicked every time."""
    v, f, z_min = rough_box()
    cfg = Config(scene=SceneParams(hull_tolerance_mm=0.0, contact_gap_mm=0.0, bed="plate"),
                 sim=SimParams(backend="mujoco", settle_s=1.05, lift_s=1.1))
    mjm, info, _ = build_scene([(v, f)], z_min, cfg.plan, cfg.scene, cfg.sim)
    tr = trace_mujoco(Lift.of(cfg, mjm, info), MID, INWARD, 2000, tip_z=info.tip_z_m - 5e-3)
    m = tr.t >= 0.05
    n = np.array([len(c["dist"]) for c in tr.contacts])[m]
    assert np.count_nonzero(np.diff(n)) > 20
    assert np.abs(np.diff(tr.vel[m, 3:], axis=0)).max() > 0.1
