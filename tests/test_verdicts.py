"""The verdict rules: the vectorised NumPy tracker against the rules applied one step at a time
(verdicts.StepwiseTracker, the specification), and the Warp kernels (on Warp's CPU device)
against the tracker."""

import dataclasses
import math

import numpy as np
import pytest
from helpers import KernelWorlds, loads, world_state

from wiregrasp_batch.physics.codes import Finish
from wiregrasp_batch.physics.drive import LiftMotion
from wiregrasp_batch.physics.state import FIELDS, NAMES
from wiregrasp_batch.physics.tracker import VerdictTracker
from wiregrasp_batch.physics.verdicts import (
    FALL,
    SUCCESS,
    TILT,
    UNDECIDED,
    UNSTABLE,
    StepwiseTracker,
    VerdictRules,
    final_verdicts,
    lean_yaw,
    tilt_angle,
)

MOTION = LiftMotion(settle_s=0.05, lift_speed_m_s=0.1, lift_height_m=0.8, timestep_s=0.0005)
RULES = VerdictRules(slack_m=0.5e-3, fall_m=5e-3, tilt_rad=math.radians(10), max_speed_m_s=20.0,
                     never_m=0.0101, pickup_steps=3)


def trajectories(nworld=60, nstep=500, dt=0.0005, seed=0):
    """Random mixes of following the wires, sliding, tilting, blowing up (NaN or fast, also
    while settling), being thrown up, never picked up (the bed keeps its load), and noise;
    penetrations with a few NaN; the bed's load (1 N on the bed, 0 once lifted)."""
    rng = np.random.default_rng(seed)
    t = (np.arange(nstep) + 1) * dt
    rise = MOTION.rise(t)
    z0 = rng.uniform(-1e-3, 1e-3, nworld)
    pos = np.zeros((nworld, nstep, 3))
    pos[..., 2] = z0[:, None] + np.maximum(rise - 0.5e-3, 0)[None]
    pos[..., :2] = rng.normal(0, 1e-4, (nworld, nstep, 2))
    ang = np.zeros((nworld, nstep))
    vel = rng.normal(0, 0.05, (nworld, nstep, 6))
    for w in range(nworld):
        kind, s0 = w % 7, int(rng.integers(1, nstep - 1))
        if kind == 1:  # slides off
            pos[w, s0:, 2] -= np.linspace(0, rng.uniform(0.002, 0.02), nstep - s0)
        elif kind == 2:  # tilts
            ang[w, s0:] = np.linspace(0, math.radians(rng.uniform(5, 25)), nstep - s0)
        elif kind == 3:  # blows up (maybe while settling)
            pos[w, s0:, int(rng.integers(3))] = np.nan
        elif kind == 4:  # a speed spike
            vel[w, s0, 0] = 1e3
        elif kind == 5:  # thrown up
            pos[w, s0:, 2] += np.linspace(0, 0.03, nstep - s0)
        pos[w] += rng.normal(0, 2e-6, pos[w].shape)
    axis = rng.normal(size=(nworld, 1, 3))
    axis /= np.linalg.norm(axis, axis=2, keepdims=True)
    quat = np.concatenate([np.cos(ang / 2)[..., None], np.sin(ang / 2)[..., None] * axis], 2)
    pen = np.abs(rng.normal(0, 3e-5, (nworld, nstep, 2)))
    pen[rng.random((nworld, nstep)) < 0.001] = np.nan
    bed = loads(pos)
    # kicks of a step or two (the part in the air, carried by nothing): no pick-up
    bed[rng.random(bed.shape[:2]) < 0.02] = 0.0
    bed[6::7] = (1.0, 0.0)  # hooks that never get under the part
    return t, pos, quat, vel, pen, bed


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorised_tracker_gives_the_stepwise_bits_in_any_chunking(seed):
    t, pos, quat, vel, pen, bed = trajectories(seed=seed)
    nw = pos.shape[0]
    ref = StepwiseTracker(nw, MOTION, RULES, np.zeros(nw))
    ref.update(t, pos, quat, vel, pen, bed)
    assert set(np.unique(ref.code)) == {UNDECIDED, FALL, TILT, UNSTABLE}  # every rule fires
    assert (ref.t_pickup[6::7] < 0).all() and (ref.code[6::7] != UNDECIDED).all()
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.choice(np.arange(1, len(t)), 9, replace=False))
    for bounds in ([0, len(t)], [0, *cuts, len(t)], [0, 99, 100, 101, len(t)]):
        tr = VerdictTracker(nw, MOTION, RULES, np.zeros(nw))
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            tr.update(t[a:b], pos[:, a:b], quat[:, a:b], vel[:, a:b], pen[:, a:b], bed[:, a:b])
        for name in NAMES:  # every field of the per-world state
            assert np.array_equal(getattr(tr, name), getattr(ref, name), equal_nan=True), name


def test_tracker_updates_only_the_worlds_it_is_given():
    """``worlds=``: rows of a subset (as MuJoCo C rolls out only undecided worlds) give the
    same state as the full arrays; the other worlds are untouched."""
    t, pos, quat, vel, pen, bed = trajectories(seed=4)
    nw = pos.shape[0]
    full = VerdictTracker(nw, MOTION, RULES, np.zeros(nw))
    full.update(t, pos, quat, vel, pen, bed)
    sub = np.arange(0, nw, 3)
    part = VerdictTracker(nw, MOTION, RULES, np.zeros(nw))
    part.update(t[:200], pos[sub, :200], quat[sub, :200], vel[sub, :200], pen[sub, :200],
                bed[sub, :200], worlds=sub)
    part.update(t[200:], pos[sub, 200:], quat[sub, 200:], vel[sub, 200:], pen[sub, 200:],
                bed[sub, 200:], worlds=sub)
    others = np.setdiff1d(np.arange(nw), sub)
    fresh = VerdictTracker(nw, MOTION, RULES, np.zeros(nw))
    assert fresh.code.tolist() == [UNDECIDED] * nw
    for name in ("code", "t_fail", "max_tilt", "max_slip", "rise", "pen_wire", "t_pickup"):
        a, b = getattr(part, name), getattr(full, name)
        assert np.array_equal(a[sub], b[sub], equal_nan=True), name
        # never touched: still at the reset value (zero, the code undecided)
        assert np.array_equal(a[others], getattr(fresh, name)[others]), name
        assert name in ("code", "t_pickup") or not np.any(a[others]), name


def test_lean_and_yaw_split_a_rotation_about_the_vertical():
    """A turn about z is all yaw, a tip about a horizontal axis all lean, and a part first
    turned then tipped shows each; the paper's total rotation is never more than their sum."""
    def about(axis, deg):
        h = math.radians(deg) / 2
        return np.r_[math.cos(h), math.sin(h) * np.asarray(axis, float)]

    def mul(a, b):
        w0, v0, w1, v1 = a[0], a[1:], b[0], b[1:]
        return np.r_[w0 * w1 - v0 @ v1, w0 * v1 + w1 * v0 + np.cross(v0, v1)]

    ref = about([0, 0, 1], 30.0)  # the settled orientation, itself turned
    cases = [(about([0, 0, 1], 9.0), 0.0, 9.0), (about([1, 0, 0], 4.0), 4.0, 0.0),
             (about([1, 1, 0] / np.sqrt(2), 2.0), 2.0, 0.0),
             (mul(about([0, 1, 0], 3.0), about([0, 0, 1], 7.0)), 3.0, 7.0)]
    for rel, lean_deg, yaw_deg in cases:
        q = mul(rel, ref)  # world-frame relative rotation applied to the settled pose
        lean, yaw = lean_yaw(q, ref)
        assert math.degrees(lean) == pytest.approx(lean_deg, abs=1e-9)
        assert math.degrees(yaw) == pytest.approx(yaw_deg, abs=1e-9)
        assert tilt_angle(q, ref) <= lean + yaw + 1e-12


# ---- the Warp kernels against the NumPy tracker, on synthetic trajectories ----

def synthetic(nworld=7, nstep=400, dt=0.0005, seed=3):
    """Part trajectories: follows the wires, slips, tilts, blows up, never lifted, noisy,
    thrown up off the wires; and the bed's load on them."""
    rng = np.random.default_rng(seed)
    t = (np.arange(nstep) + 1) * dt
    rise = MOTION.rise(t)
    pos = np.zeros((nworld, nstep, 3))
    quat = np.zeros((nworld, nstep, 4))
    quat[..., 0] = 1
    vel = np.zeros((nworld, nstep, 6))
    for w in range(nworld):
        pos[w, :, 2] = 0.005 + np.maximum(rise - 0.5e-3, 0)
    pos[1, 250:, 2] -= np.linspace(0, 0.01, nstep - 250)  # slides down 10 mm
    ang = np.linspace(0, math.radians(20), nstep)  # tilts 20 degrees about x
    quat[2, :, 0], quat[2, :, 1] = np.cos(ang / 2), np.sin(ang / 2)
    pos[3, 300:, 2] = np.nan  # blows up
    vel[3, 200, 0] = 1e3
    pos[4, :, 2] = 0.005  # never lifted
    pos[5] += rng.normal(0, 1e-5, pos[5].shape)
    pos[6, 250:, 2] += np.linspace(0, 0.03, nstep - 250)  # flies 30 mm up, slower than 20 m/s
    return t, pos, quat, vel, loads(pos)


# How near the kernels' float32 state comes to the twin's float64, per field: the tolerance of
# a quantity of its unit (m, rad, s, rad/s, m/s; codes and counts exactly).
KERNEL_ATOL = {"max_tilt": 1e-4, "max_lean_yaw": 1e-4, "ref_quat": 1e-6, "win_quat": 1e-6,
               "t_fail": 1e-6, "t_decided": 1e-6, "t_pickup": 1e-6}


def test_verdict_kernel_matches_numpy_reference():
    """Every field of the per-world state (``state.FIELDS``) the kernel keeps is the twin's:
    codes, counts and steps exactly, the rest to float32's precision; then the final verdicts
    of ``collect`` are ``final_verdicts``', the counts reduced on the device."""
    wp = pytest.importorskip("warp")
    from wiregrasp_batch.physics import lift_kernels as kernels
    from wiregrasp_batch.physics import state

    t, pos, quat, vel, bed = synthetic()
    nworld, nstep = pos.shape[:2]
    ref = VerdictTracker(nworld, MOTION, RULES, np.zeros(nworld))
    ref.update(t, pos, quat, vel, None, bed)
    with wp.ScopedDevice("cpu"):
        kw = KernelWorlds(MOTION, RULES, nworld, nstep)
        for s in range(nstep):
            # world 4 overflows from the start; world 1 only at the last step, after its fall
            kw.step(t[s], pos[:, s], quat[:, s], vel[:, s], bed[:, s],
                    [0, 8 * (s == nstep - 1), 0, 0, 8, 0, 0])
        k = kw.state()
        t_end = float(t[-1])
        # overflow bits and metrics are frozen at the failure: world 1's late overflow is not
        # seen, world 2's tilt stops at the step that crossed 10 degrees (of its 20)
        assert k["overflow"].tolist() == [0, 0, 0, 0, 8, 0, 0]
        step_deg = 20.0 / (nstep - 1)
        assert 10.0 < math.degrees(k["max_tilt"][2]) <= 10.0 + step_deg + 1e-3
        # each world's grasp collected (world w runs grasp w): final verdicts per grasp; world
        # 5 went deep into a wire
        floats = kw.arrays["float"].numpy()
        floats[state.Row.pen_wire] = [0, 0, 0, 0, 0, 1e-3, 0]
        kw.arrays["float"].assign(floats)
        results = kernels.world({kind: wp.zeros_like(a) for kind, a in kw.arrays.items()})
        untrusted = wp.zeros(nworld, dtype=int)
        pool = kernels.Pool()
        pool.slot = wp.array(np.arange(nworld, dtype=np.int32))
        pool.reset, pool.progress = wp.zeros(nworld, dtype=int), wp.zeros(2, dtype=int)
        pool.counts, pool.ngrasp = wp.zeros(4, dtype=int), nworld
        run = kernels.Run()
        run.nstep, run.end_s, run.retire, run.flush = nstep, t_end, 1, 0
        run.min_rise_m = MOTION.min_rise_m(t_end)
        rules = kernels.verdict_rules(dataclasses.replace(RULES, max_penetration_m=0.8e-3), 8)
        wp.launch(kernels.collect, dim=nworld, inputs=[run, rules, pool, kw.world],
                  outputs=[pool, results, untrusted])
        res = world_state(results)
        counts = pool.counts.numpy()
    assert k["code"].tolist() == [UNDECIDED, FALL, TILT, UNSTABLE, FALL, UNDECIDED, UNSTABLE]
    fail = ref.code != UNDECIDED
    # the kernel alone ends an undecided world at its lift's end, and alone sees the overflow
    k["finish"] = np.where(k["finish"] == Finish.ENDED, Finish.RUNNING, k["finish"])
    k["overflow"] = ref.overflow
    for f in FIELDS:  # every field, the kernel's against the twin's
        a, b = k[f.name], getattr(ref, f.name)
        if f.name == "t_fail":  # undefined where nothing failed
            a, b = a[fail], b[fail]
        if f.kind == "int":
            assert np.array_equal(a, b), f.name
        else:
            assert np.allclose(a, b, rtol=1e-4, atol=KERNEL_ATOL.get(f.name, 2e-6),
                               equal_nan=True), f.name
    assert np.allclose(res["max_lean_yaw"], ref.max_lean_yaw, atol=1e-4)  # collected per grasp
    ref_code, _ = final_verdicts(ref.code, ref.t_fail, ref.rise, t_end, MOTION,
                                 untrusted=np.array([0, 0, 0, 0, 1, 1, 0], bool))
    assert np.array_equal(res["code"], ref_code)
    assert res["code"].tolist() == [SUCCESS, FALL, TILT, UNSTABLE, UNSTABLE, UNSTABLE,
                                    UNSTABLE]
    assert untrusted.numpy().tolist() == [0, 0, 0, 0, 1, 1, 0]
    assert counts.tolist() == np.bincount(ref_code, minlength=4).tolist()


def test_a_part_never_picked_up_is_a_fall_once_no_tip_can_reach_under_it():
    """World 4 stays on the bed, its load never taken: it is a fall once the hooks rose by
    ``never_m``, at the hooks' speed; the others were picked up as they left the bed."""
    t, pos, quat, vel, bed = synthetic()
    ref = VerdictTracker(len(pos), MOTION, RULES, np.zeros(len(pos)))
    ref.update(t, pos, quat, vel, None, bed)
    assert ref.code[4] == FALL and ref.t_pickup[4] == -1
    assert MOTION.rise(ref.t_fail[4]) == pytest.approx(RULES.never_m,
                                                       abs=MOTION.lift_speed_m_s * 6e-4)
    assert ref.fail_speed[4, 1] == pytest.approx(MOTION.lift_speed_m_s)
    lifted = [0, 1, 2, 5]
    assert np.all(ref.t_pickup[lifted] > MOTION.settle_s)


def test_a_part_kicked_off_the_bed_is_no_pick_up():
    """With ``pickup_steps`` 3: the bed's load dropping for two steps (a wire touching the
    part) is no pick-up; the part in the air for longer, carried by neither the bed nor the
    hooks (a tip's impact kicked it up), is none either; the hooks carrying it for good are,
    on their third step."""
    nstep = 400
    t = (np.arange(nstep) + 1) * 0.0005
    pos = np.zeros((1, nstep, 3))
    quat = np.zeros((1, nstep, 4))
    quat[..., 0] = 1.0
    vel = np.zeros((1, nstep, 6))
    bed = np.zeros((1, nstep, 2))
    bed[0, :, 0] = 1.0
    bed[0, 150:152, 0] = 0.0
    bed[0, 180:200, 0] = 0.0  # 10 ms in the air
    bed[0, 300:] = (0.05, 0.95)
    for tr in (StepwiseTracker(1, MOTION, RULES, np.zeros(1)),
               VerdictTracker(1, MOTION, RULES, np.zeros(1))):
        tr.update(t, pos, quat, vel, None, bed)
        assert tr.t_pickup[0] == t[302]
        assert tr.pickup_run[0] == 3
