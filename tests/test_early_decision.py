"""The early success rule (a grasp proven steady is decided then), settling once per part and
the world pool: the NumPy twin against the rule applied step by step and against the kernels,
both backends against the full lift on the box."""

import dataclasses
import math

import numpy as np
import pytest
from helpers import KernelWorlds, loads

from wiregrasp_batch.physics.drive import LiftMotion
from wiregrasp_batch.physics.state import NAMES
from wiregrasp_batch.physics.tracker import VerdictTracker
from wiregrasp_batch.physics.verdicts import (
    FALL,
    SUCCESS,
    TILT,
    UNDECIDED,
    Finish,
    StepwiseTracker,
    VerdictRules,
)

DT = 0.0005
# Synthetic lifts: 0.3 s, settling 0.05 s, windows of 0.05 s (100 steps); the hooks' stop lies
# beyond the end unless a test moves it.
MOTION = LiftMotion(settle_s=0.05, lift_speed_m_s=0.1, lift_height_m=0.8, timestep_s=DT,
                    t_end_s=0.3)
RULES = VerdictRules(slack_m=0.5e-3, fall_m=5e-3, tilt_rad=math.radians(10), max_speed_m_s=20.0,
                     steady_steps=100, steady_window_s=100 * DT, steady_drift_m=1e-5,
                     steady_rot_rad=math.radians(0.01), steady_speed_m_s=1e-3,
                     steady_spin_rad_s=math.radians(1.0), never_m=0.0101)
# the hooks stop at 0.25 s: 20 mm up
STOPPING = dataclasses.replace(MOTION, lift_height_m=0.02, stop_step=500, jump_step=480)
KINDS = ("steady", "sinks 1 mm/s", "turns 1 deg/s", "jitters 5 mm/s", "slides 1 mm/s sideways",
         "spins", "near the tilt limit, turning 0.1 deg/s", "left on the bed", "noisy steady")


def lifts(nstep=600, motion=MOTION, seed=0):
    """One world per KINDS entry: times (n,), pos (k, n, 3), quat (k, n, 4), vel (k, n, 6)."""
    rng = np.random.default_rng(seed)
    t = (np.arange(nstep) + 1) * DT
    k = len(KINDS)
    carried = np.maximum(motion.rise(t) - RULES.slack_m, 0.0)
    after = np.maximum(t - (motion.settle_s + RULES.slack_m / motion.lift_speed_m_s), 0.0)
    pos = np.zeros((k, nstep, 3))
    pos[..., 2] = 0.01 + carried
    vel = np.zeros((k, nstep, 6))
    vel[..., 2] = np.where(carried > 0, motion.speed(t), 0.0)
    ang = np.zeros((k, nstep))
    pos[1, :, 2] -= 1e-3 * after
    ang[2] = math.radians(1.0) * after
    vel[3, :, 0] = 5e-3 * np.sin(2 * np.pi * 40 * t)
    pos[4, :, 0] += 1e-3 * after
    vel[5, :, 3] = np.where(after > 0, math.radians(5.0), 0.0)
    ang[6] = np.where(after > 0, math.radians(9.985) + math.radians(0.1) * after, 0.0)
    pos[7, :, 2] = 0.01
    vel[7, :, 2] = 0.0
    pos[8] += rng.normal(0, 1e-7, pos[8].shape)
    quat = np.zeros((k, nstep, 4))
    quat[..., 0], quat[..., 1] = np.cos(ang / 2), np.sin(ang / 2)
    return t, pos, quat, vel


def track(t, pos, quat, vel, bounds=None, motion=MOTION, rules=RULES):
    tr = VerdictTracker(len(pos), motion, rules, np.zeros(len(pos)))
    bounds = bounds or [0, len(t)]
    bed = loads(pos)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        tr.update(t[a:b], pos[:, a:b], quat[:, a:b], vel[:, a:b], None, bed[:, a:b])
    return tr


def test_only_a_steady_lift_is_decided_and_in_any_chunking():
    """The steady and the noisy-steady lifts are decided at the end of their first window
    (picked up once 5.5 mm up: 0.11 s, + 0.05 s); sinking, turning, jittering, sliding,
    spinning, creeping towards the tilt limit and never lifted are not. Chunked anyhow, the
    tracker holds the same bits (its window runs step by step)."""
    t, pos, quat, vel = lifts()
    ref = track(t, pos, quat, vel)
    assert ref.steady.tolist() == [True] + [False] * 7 + [True]
    picked = MOTION.settle_s + (RULES.clear_m + RULES.slack_m) / MOTION.lift_speed_m_s  # tips
    assert np.allclose(ref.t_decided[[0, 8]], picked + RULES.steady_window_s, atol=2 * DT)
    assert ref.code[7] == FALL and ref.code[6] == TILT  # left on the bed; crossed 10 degrees
    assert np.all(ref.code[[1, 2, 3, 4, 5]] == UNDECIDED)  # never proven, never failed: run on
    rng = np.random.default_rng(1)
    for bounds in ([0, 1, 250, 251, 600], [0, *np.sort(rng.choice(599, 7, replace=False) + 1),
                                            600]):
        tr = track(t, pos, quat, vel, bounds)
        for name in VerdictTracker.STATE:
            assert np.array_equal(getattr(tr, name), getattr(ref, name)), name


def test_a_decided_world_is_frozen():
    """After its decision a steady world's tilt, slip and rise stop being updated: a tilt that
    begins later is not seen (a failure would be, without the rule)."""
    t, pos, quat, vel = lifts()
    late = t > 0.2
    quat[0, late, 0] = np.cos(math.radians(20) / 2)
    quat[0, late, 1] = np.sin(math.radians(20) / 2)
    early = track(t, pos, quat, vel)
    full = track(t, pos, quat, vel, rules=dataclasses.replace(RULES, steady_steps=0))
    assert early.steady[0] and early.code[0] == UNDECIDED and early.max_tilt[0] < 1e-6
    assert full.code[0] == TILT


def test_a_steady_world_before_the_stop_jumps_to_it():
    """With the hooks' stop ahead (here at 0.25 s), a window proven steady makes the world
    jump to shortly before the stop instead of deciding; the tracker reports the step and the
    jump, and the motion's jump raises the part with the wires."""
    t, pos, quat, vel = lifts(motion=STOPPING)
    tr = track(t, pos, quat, vel, motion=STOPPING)
    j = int(tr.jump_at[0])
    assert j >= 0 and not tr.steady[0]
    assert j + 1 + tr.jump_by[0] == 480  # lands on jump_step (counts are steps done)
    z, t1 = STOPPING.jump(pos[0, j, 2], t[j], int(tr.jump_by[0]))
    assert t1 == pytest.approx(480 * DT)
    assert z - pos[0, j, 2] == pytest.approx(0.1 * tr.jump_by[0] * DT)


def kernel_run(t, pos, quat, vel, motion=MOTION):
    """The verdict kernel (lift_kernels.judge_step) over the trajectories on Warp's CPU device.
    Returns the world state as NumPy and the time / height / step of each world after each
    step."""
    wp = pytest.importorskip("warp")

    k, n = pos.shape[:2]
    bed = loads(pos)
    with wp.ScopedDevice("cpu"):
        kw = KernelWorlds(motion, RULES, k, n)
        after = []
        for s in range(n):
            kw.step(t[s], pos[:, s], quat[:, s], vel[:, s], bed[:, s])
            after.append((kw.data.time.numpy().copy(), kw.data.qpos.numpy()[:, 2].copy(),
                          kw.state()["step"]))
        return kw.state(), after


def test_kernel_decides_as_the_numpy_twin():
    """judge_step (float32) against VerdictTracker (float64) on the synthetic lifts: the
    same worlds decided, at the same step, the same failures, close metrics; undecided worlds
    are marked at the end of their lift (ENDED)."""
    t, pos, quat, vel = lifts()
    ref = track(t, pos, quat, vel)
    k, _ = kernel_run(t, pos, quat, vel)

    assert np.array_equal(k["code"], ref.code)
    assert ((k["finish"] == Finish.STEADY) == ref.steady).all()
    ended = (ref.code == UNDECIDED) & ~ref.steady
    assert ((k["finish"] == Finish.ENDED) == ended).all()
    assert np.allclose(k["t_decided"][ref.steady], ref.t_decided[ref.steady], atol=1e-6)
    fail = ref.code != UNDECIDED  # world 6 crosses 10 degrees at 5e-5 degree a step: one step apart
    assert np.allclose(k["t_fail"][fail], ref.t_fail[fail], atol=DT + 1e-6)
    assert np.allclose(k["max_tilt"], ref.max_tilt, atol=1e-4)
    assert np.allclose(k["max_slip"], ref.max_slip, atol=2e-6)
    same = np.arange(len(KINDS)) != 6  # a step apart, its rise 0.05 mm
    assert np.allclose(k["rise"][same], ref.rise[same], atol=2e-6)


def test_kernel_jumps_as_the_numpy_twin():
    """The jump in the kernel: at the step the twin reports, the world's time, its part's
    height and its step count move to just before the stop, by the motion's jump."""
    t, pos, quat, vel = lifts(motion=STOPPING)
    ref = track(t, pos, quat, vel, motion=STOPPING)
    _, after = kernel_run(t, pos, quat, vel, motion=STOPPING)
    assert (ref.jump_at >= 0).any()
    for w in np.flatnonzero(ref.jump_at >= 0):
        j = int(ref.jump_at[w])
        time, z, step = after[j]
        z1, t1 = STOPPING.jump(pos[w, j, 2], t[j], int(ref.jump_by[w]))
        assert step[w] == 480
        assert time[w] == pytest.approx(t1, abs=1e-6) and z[w] == pytest.approx(z1, abs=1e-6)


# ---- the box of tests/test_physics.py on both backends ----

BOX_LIFT = dict(lift_s=1.0, settle_s=0.05, lift_height_mm=40.0)  # the hooks stop at 0.45 s


def box_run(backend, poses=None, **sim):
    from helpers import box_part, known_grasps

    from wiregrasp_batch.params import Config, SimParams
    from wiregrasp_batch.physics.validate import validate_grasps

    cfg = Config(sim=SimParams(backend=backend, **{**BOX_LIFT, **sim}))
    return validate_grasps(box_part(), poses or known_grasps(), cfg).result


@pytest.mark.parametrize("backend", ["mujoco", "cpu"])
def test_early_rule_keeps_the_box_verdicts(backend):
    """The box's known grasps: lifted level, all on one side, tips outward. With the early
    rule the lifted one is proven steady before the stop, jumps to it, is simulated through it
    and decided in the hold; verdicts are those of the full lift, the failures' times too, and
    its tilt and slip (up to the decision) are no more than the full lift's."""
    if backend == "cpu":
        pytest.importorskip("mujoco_warp")
    early, full = box_run(backend), box_run(backend, early_success=False)
    assert early.code.tolist() == full.code.tolist() == [SUCCESS, early.code[1], FALL]
    assert early.code[1] != SUCCESS
    stop = 0.05 + 0.04 / 0.1
    assert stop + 0.25 < early.t_decided_s[0] < 1.0 - 0.1  # after a window in the hold
    assert full.t_decided_s[0] == pytest.approx(1.0)
    assert np.allclose(early.t_decided_s[1:], early.t_fail_s[1:])
    assert np.allclose(early.t_fail_s[1:], full.t_fail_s[1:], atol=1e-3)
    assert early.max_tilt_rad[0] <= full.max_tilt_rad[0] + 1e-6
    assert early.max_slip_m[0] <= full.max_slip_m[0] + 1e-7
    assert early.rise_m[0] > 0.035  # carried to the top
    assert not early.untrusted.any()


def test_a_box_sliding_slowly_off_its_tips_is_not_called_a_success():
    """The rig tilted by 0.021 rad (gravity's horizontal part along y) and the tips nearly
    frictionless (0.02; the bed grips, 1.0): the box, held by two hooks on each of its x sides,
    slides along y, at 2-4 mm/s in its first half second (under the speed tolerance), and tips
    off the tips' ends after about 1.4 s. Its position drifts out of tolerance, so the early
    rule leaves it running, and it tilts as in the full lift."""
    from helpers import H, box_part

    from wiregrasp_batch.params import Config, SimParams
    from wiregrasp_batch.physics.mujoco_c import run_mujoco
    from wiregrasp_batch.physics.scene import build_scene
    from wiregrasp_batch.physics.types import Lift
    from wiregrasp_batch.planning.hooks import HookPoses

    poses = HookPoses(xy_m=np.array([[[-H, -0.01], [-H, 0.01], [H, -0.01], [H, 0.01]]]),
                      yaw_rad=np.array([[0.0, 0.0, np.pi, np.pi]]))
    part = box_part()
    out, chunks = {}, []
    for early in (True, False):
        cfg = Config(sim=SimParams(backend="mujoco", lift_s=3.5, settle_s=0.05,
                                   early_success=early))
        mjm, info, _ = build_scene([(part.vertices, part.faces.astype(np.int32))],
                                   float(part.bounds_m[0, 2]), cfg.plan, cfg.scene, cfg.sim)
        mjm.opt.gravity[:] = (0.0, 9.81 * math.sin(0.021), -9.81 * math.cos(0.021))
        mjm.geom_friction[:, 0] = 0.02
        mjm.geom_friction[info.bed_geom, 0] = 1.0
        lift = Lift.of(cfg, mjm, info)
        out[early] = run_mujoco(lift, poses.xy_m, poses.yaw_rad, cfg.sim.nstep, nthread=1,
                                on_chunk=lambda *a: chunks.append(a))
    times = np.concatenate([np.broadcast_to(c[0], c[1].shape[:2])[0] for c in chunks])
    vel = np.concatenate([np.asarray(c[3])[0] for c in chunks])
    s = int(np.argmax(times >= 0.25))  # picked up at 0.11 s
    assert np.linalg.norm(vel[s, :3] - [0, 0, 0.1]) < 5e-3 < lift.rules.steady_speed_m_s
    assert out[True].code[0] == out[False].code[0] == TILT
    assert out[True].t_fail_s[0] == pytest.approx(out[False].t_fail_s[0])
    assert out[True].t_fail_s[0] > 1.0


def test_run_records_when_each_verdict_was_decided(tmp_path):
    """`run` writes t_decided_s per combination (results.json and combinations.csv): with
    the early rule the successes' come before the lift's end, with --full-lift at it; the
    verdicts are the same."""
    import csv
    import json

    import shapes

    from wiregrasp_batch.cli import main

    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    docs = {}
    for flag in ([], ["--full-lift"]):
        out = tmp_path / ("full" if flag else "early")
        assert main(["run", str(stl), "--out", str(out), "--backend", "mujoco", "--lift-s", "1",
                     "--settle-s", "0.05", "--lift-height-mm", "40", "--max-combinations", "4",
                     "--trials", "0", *flag]) == 0
        docs[bool(flag)] = json.loads((out / "results.json").read_text())
        with open(out / "combinations.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        assert [float(r["t_decided_s"]) for r in rows] == [
            c["t_decided_s"] for c in docs[bool(flag)]["combinations"]]
    early, full = (docs[k]["combinations"] for k in (False, True))
    assert [c["verdict"] for c in early] == [c["verdict"] for c in full]
    for e, f in zip(early, full, strict=True):
        if e["verdict"] == "success":
            assert e["t_decided_s"] < 0.95 and f["t_decided_s"] == 1.0
        else:
            assert e["t_decided_s"] == e["t_fail_s"]
    assert any(c["verdict"] == "success" for c in early)


def test_a_store_from_before_gains_the_decision_time(tmp_path):
    """A results.sqlite whose combinations table has no t_decided_s column gets it when
    opened; rows written then keep it."""
    import sqlite3

    from wiregrasp_batch.sweep.store import APPLICATION_ID, SCHEMA, Store

    path = str(tmp_path / "results.sqlite")
    old = SCHEMA.replace("  t_decided_s REAL,\n", "")
    conn = sqlite3.connect(path)
    conn.executescript(old)
    conn.execute(f"PRAGMA application_id={APPLICATION_ID}")  # a store: its id says so
    conn.commit()
    conn.close()
    st = Store(path)
    hooks = [{"x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0}] * 4
    row = {"sha256": "a" * 64, "params_hash": "p", "path": "x.stl", "status": "done"}
    st.write_part(row, [{"indices": [0, 1, 2, 3], "verdict": "success", "t_fail_s": None,
                         "t_decided_s": 0.71, "max_tilt_deg": 0.1, "max_slip_mm": 0.0,
                         "max_penetration_mm": 0.06, "trusted": True, "hooks": hooks}])
    got = st.conn.execute("SELECT verdict, t_decided_s FROM combinations").fetchall()
    st.close()
    assert got == [("success", 0.71)]


def test_steady_drift_script_on_the_box(tmp_path, capsys):
    """scripts/steady_drift.py against a --full-lift run of the box: its lifted grasps are
    proven at every tolerance multiple, and no failure is called a success."""
    import importlib.util
    import json
    import os

    import shapes

    from wiregrasp_batch.cli import main

    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    opts = ["--lift-s", "0.6", "--settle-s", "0.05", "--max-combinations", "4"]
    assert main(["run", str(stl), "--out", str(tmp_path / "ref"), "--backend", "mujoco",
                 "--full-lift", *opts]) == 0
    here = os.path.dirname(os.path.abspath(__file__))
    spec = importlib.util.spec_from_file_location(
        "steady_drift", os.path.join(here, "..", "scripts", "steady_drift.py"))
    sd = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sd)
    capsys.readouterr()
    sd.main([str(stl), "--reference", str(tmp_path / "ref"), "--success-s", "0.6",
             "--json", str(tmp_path / "d.json"), "--", *opts])
    doc = json.loads((tmp_path / "d.json").read_text())
    assert doc["n_grasps"] == 4
    for m in doc["multiples"]:
        assert m["successes_proven"] == doc["n_success_full_lift"] > 0
        assert m["failures_called_success"] == 0
    assert json.loads(capsys.readouterr().out)["n_grasps"] == 4


# ---- settling once ----


@pytest.mark.parametrize("backend", ["mujoco", "cpu"])
def test_settling_once_gives_the_bits_of_settling_each_world(backend):
    """The box rests still on the bed while settling, its hooks clear of it: every world
    started from one settled world gives the same bits as every world settling on its own."""
    if backend == "cpu":
        pytest.importorskip("mujoco_warp")
    once, each = box_run(backend), box_run(backend, settle_once=False)
    for name in ("code", "t_fail_s", "t_decided_s", "max_tilt_rad", "max_slip_m", "rise_m",
                 "pen_wire_m", "pen_bed_m", "untrusted"):
        assert np.array_equal(getattr(once, name), getattr(each, name)), name


@pytest.mark.parametrize("backend", ["mujoco", "cpu"])
def test_a_part_that_moves_while_settling_settles_in_every_world(backend):
    """The settled state stands for every world only if the part moved less than half the tip
    gap while settling. The box at rest: one world's state, its references those of every
    world. The rig tilted by 0.05 rad on a slippery bed (friction 0.02): in powder the box is
    held where it was printed, on a bare plate it slides while settling, so every world
    settles on its own, with a note."""
    if backend == "cpu":
        pytest.importorskip("mujoco_warp")
    from helpers import box_scene

    from wiregrasp_batch.physics import backends

    device = None if backend == "mujoco" else "cpu"
    for bed in ("powder", "plate"):
        poses, cfg, lift = box_scene(backend, bed)
        mjm = lift.mjm
        notes = []
        live = backends.settle_once(lift, poses, cfg.sim, backend, device, notes)
        assert live is not None and not notes
        assert live.step.tolist() == [int(round(cfg.sim.settle_s / cfg.sim.timestep_s))]
        assert abs(live.qpos[0, 2]) < 1e-6 and abs(live.ref_z[0] - live.qpos[0, 2]) < 1e-6
        mjm.opt.gravity[:] = (9.81 * math.sin(0.05), 0.0, -9.81 * math.cos(0.05))
        mjm.geom_friction[:, 0] = 0.02
        live = backends.settle_once(lift, poses, cfg.sim, backend, device, notes)
        if bed == "powder":
            assert live is not None and not notes and abs(live.qpos[0, 0]) < 0.05e-3
        else:
            assert live is None
            assert len(notes) == 1 and "every world settles on its own" in notes[0]


def test_settle_helpers():
    """The settle's step count follows the tracker's rule (time after the step <= settle_s);
    the displacement bound adds the rotation's chord at the part's radius."""
    from wiregrasp_batch.physics.settle import displacement_bound_m, settle_steps

    assert settle_steps(0.1, 0.0005) == 200 and settle_steps(0.05, 0.0005) == 100
    assert settle_steps(0.0, 0.0005) == 0
    q0 = np.array([0, 0, 0, 1.0, 0, 0, 0])
    a = math.radians(1.0)
    q = np.array([0.001, 0, 0, math.cos(a / 2), math.sin(a / 2), 0, 0])
    assert displacement_bound_m(q, q0, 0.05) == pytest.approx(0.001 + 2 * math.sin(a / 2) * 0.05)


# ---- the world pool ----


def box_grasps(n=24, seed=0):
    """``n`` grasps of the box with a mix of verdicts: one hook on each side at a random place
    along it (lifted level), or two sides left bare (tips over), and the three known grasps."""
    from helpers import H, known_grasps

    from wiregrasp_batch.planning.hooks import HookPoses

    rng = np.random.default_rng(seed)
    inward = np.array([np.pi, 0.0, -np.pi / 2, np.pi / 2])
    xy, yaw = [], []
    for k in range(n):
        a = rng.uniform(-0.012, 0.012, 4)
        sides = [[H, a[0]], [-H, a[1]], [a[2], H], [a[3], -H]]
        if k % 3 == 2:  # all four hooks on two adjacent sides
            sides = [[H, a[0]], [H, -a[0] / 2], [a[2], H], [-a[2] / 2, H]]
            xy.append(sides)
            yaw.append(inward[[0, 0, 2, 2]])
            continue
        xy.append(sides)
        yaw.append(inward)
    g = known_grasps()
    return HookPoses(xy_m=np.concatenate([np.array(xy), g.xy_m]),
                     yaw_rad=np.concatenate([np.array(yaw), g.yaw_rad]))


def test_pool_size_and_order_do_not_change_the_verdicts():
    """67 grasps of the box through a pool of 4 worlds (each world running one grasp after
    another, refilled on the device) give the bits of a pool of 64, and so do the grasps in
    reverse order: on Warp's CPU device a world's grasp depends on nothing but itself and the
    settled start."""
    pytest.importorskip("mujoco_warp")
    from helpers import box_part

    from wiregrasp_batch.params import Config, SimParams
    from wiregrasp_batch.physics import backends
    from wiregrasp_batch.physics.types import Lift
    from wiregrasp_batch.physics.validate import build_part_scene
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses = box_grasps(64)
    cfg = Config(sim=SimParams(backend="cpu", lift_s=0.6, settle_s=0.05))
    part = box_part()
    mjm, info, _ = build_part_scene(part, [(part.vertices, part.faces.astype(np.int32))], poses,
                                    cfg)
    lift = Lift.of(cfg, mjm, info)
    settled = backends.settle_once(lift, poses, cfg.sim, "cpu", "cpu", [])
    assert settled is not None
    n = len(poses.xy_m)
    out = {}
    for nworld, order in ((64, np.arange(n)), (4, np.arange(n)), (4, np.arange(n)[::-1])):
        b = WarpBatch(lift, poses.xy_m[order], poses.yaw_rad[order], "cpu", (64, 192),
                      start=settled, nworld=nworld)
        res = b.run(cfg.sim.nstep)
        assert b.nworld == nworld and not b.overflowed()
        back = np.argsort(order)
        out[(nworld, order[0])] = {k: np.asarray(getattr(res, k))[back] for k in (
            "code", "t_fail_s", "t_decided_s", "max_tilt_rad", "max_slip_m", "rise_m",
            "pen_wire_m", "pen_bed_m", "untrusted")}
        assert sum(res.counts.values()) == n
    ref = out[(64, 0)]
    assert {SUCCESS, FALL} <= set(ref["code"].tolist()) and len(set(ref["code"].tolist())) >= 3
    assert (ref["t_decided_s"][ref["code"] == SUCCESS] < 0.5).all()  # the early rule decided them
    for key in ((4, 0), (4, n - 1)):
        for name, a in ref.items():
            assert np.array_equal(out[key][name], a), (key, name)


def test_a_pool_reruns_only_the_grasps_whose_buffers_overflowed():
    """Contact buffers of 4 a world are too few for the box's grasps, of 8 for most. The
    grasps that overflowed, and only they, run again in a pool with doubled buffers (twice at
    most); their answers are then those of ample buffers, none untrusted.
    With buffers of 1 they stay overflowing through both reruns and end unstable, never a
    success."""
    pytest.importorskip("mujoco_warp")
    from helpers import box_part

    from wiregrasp_batch.params import Config, SimParams
    from wiregrasp_batch.physics import backends
    from wiregrasp_batch.physics.types import Lift
    from wiregrasp_batch.physics.validate import build_part_scene

    poses = box_grasps(n=6)
    part = box_part()
    out = {}
    for ncon in (None, 4, 1):
        cfg = Config(sim=SimParams(backend="cpu", lift_s=0.3, settle_s=0.05, nconmax=ncon))
        mjm, info, _ = build_part_scene(part, [(part.vertices, part.faces.astype(np.int32))],
                                        poses, cfg)
        notes = []
        res, live = backends.run_warp_pool(Lift.of(cfg, mjm, info), poses, "cpu", cfg.sim, 4,
                                           0, notes)
        assert live is None
        out[ncon] = (res, notes)
    ample, (four, notes4), (one, notes1) = out[None][0], out[4], out[1]
    reruns = [int(n.split()[0]) for n in notes4]  # grasps run again, at 4 then 8 contacts
    assert out[None][1] == [] and len(reruns) == 2
    assert all("rerun with doubled buffers" in n for n in notes4)
    assert reruns[0] > reruns[1] > 0  # those that fit 8 contacts were not run a third time
    assert four.code.tolist() == ample.code.tolist() and not four.untrusted.any()
    assert len(notes1) == 3 and "marked unstable" in notes1[-1]
    assert one.untrusted.all() and (one.code == 3).all() and one.counts["success"] == 0


# ---- the GPU script, run small on the CPU ----

# A ``python`` for scripts/gpu_bench.sh that records how it was called: the check answers
# $CHECK_STATUS, ``-c`` (the tiny box) runs for real, anything else (the bench) only records.
_STUB = """#!/bin/sh
printf '%s\\n' "$*" >> "$CALLS"
case "$1" in
  scripts/gpu_check.py) exit "${CHECK_STATUS:-0}" ;;
  -c) exec "$REAL_PYTHON" "$@" ;;
esac
"""


def test_gpu_bench_script_runs_small_on_the_cpu(tmp_path, capsys):
    """scripts/gpu_bench.sh --tiny --backend cpu, its three steps run here (in this process,
    so that no Python start-up or kernel load is paid twice): the correctness check (the box's
    known grasps on Warp CPU equal MuJoCo C's, full lift and early rule), the bench rows of the
    early rule, --full-lift and MuJoCo C with the same rules, side by side with their grasps/s
    and agreement, and the sweep row (two sweeps cold, the same two warm, their rates side by
    side). The script itself runs with a stand-in ``python``: it calls all three, runs the
    bench and the sweeps even when the check fails, and exits 1 then."""
    import importlib.util
    import json
    import os
    import subprocess
    import sys

    from helpers import run_cli

    pytest.importorskip("mujoco_warp")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    (tmp_path / "bin").mkdir()
    stub = tmp_path / "bin" / "python"
    stub.write_text(_STUB)
    stub.chmod(0o755)
    calls = {}
    for status in (0, 1):
        out = tmp_path / f"out{status}"
        env = {**os.environ, "OUT": str(out), "CALLS": str(tmp_path / f"calls{status}"),
               "CHECK_STATUS": str(status), "REAL_PYTHON": sys.executable,
               "PATH": f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}"}
        p = subprocess.run(["bash", "scripts/gpu_bench.sh", "--tiny", "--backend", "cpu"],
                           cwd=root, env=env, capture_output=True, text=True, timeout=120)
        assert p.returncode == status, p.stderr
        calls[status] = (tmp_path / f"calls{status}").read_text().splitlines()
        assert calls[status][0] == f"scripts/gpu_check.py cpu {out}"
        # the check failing, the bench and the sweeps still run
        assert [c.split()[2] for c in calls[status] if c.startswith("-m ")] == [
            "bench", "sweep", "sweep", "sweep", "sweep"]
        assert calls[status][-1] == f"scripts/sweep_rate.py {out}/sweep"
    assert (tmp_path / "out0" / "box.stl").exists()
    # --check-only: the check alone, its status; bench options after --: passed on to bench;
    # --sweep-only: the sweep row alone (4 sweeps, their rates)
    for args, status, n in ((["--check-only"], 1, 1), (["--sweep-only"], 0, 5),
                            (["--", "--rule-combinations", "9"], 0, 7)):
        out = tmp_path / f"extra{n}"
        env = {**os.environ, "OUT": str(out), "CALLS": str(out) + ".calls",
               "CHECK_STATUS": str(status), "REAL_PYTHON": sys.executable,
               "PATH": f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}"}
        p = subprocess.run(["bash", "scripts/gpu_bench.sh", "--backend", "cpu", *args], cwd=root,
                           env=env, capture_output=True, text=True, timeout=120)
        assert p.returncode == status, p.stderr
        got = open(str(out) + ".calls").read().splitlines()
        assert len(got) == n and (got[0] == f"scripts/gpu_check.py cpu {out}") == (n != 5)
    assert got[1].startswith("-m wiregrasp_batch bench ")
    assert got[1].endswith(f"--rule-combinations 9 --out {out}/bench")
    # the sweep row at the defaults: the shipped parts and angle_block flat, cold then warm,
    # all four on one cache
    sweeps = [c.split() for c in got[2:6]]
    assert [c[3] for c in sweeps] == ["scenes/parts", "scenes/parts/trimesh__angle_block.STL"] * 2
    assert [c[c.index("--out") + 1] for c in sweeps] == [
        f"{out}/sweep/{p}/{c}" for p in ("cold", "warm") for c in ("parts", "angle_block_flat")]
    assert {c[c.index("--cache-dir") + 1] for c in sweeps} == {f"{out}/sweep/cache"}
    assert all(("--orientation" in c) == ("angle_block_flat" in c[5]) for c in sweeps)

    spec = importlib.util.spec_from_file_location("gpu_check", os.path.join(
        root, "scripts", "gpu_check.py"))
    gpu_check = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gpu_check)
    assert gpu_check.main(["cpu", str(tmp_path / "out0")]) == 0
    check = json.loads((tmp_path / "out0" / "check.json").read_text())
    assert check["ok"] and set(check["lifts"]) == {"full lift", "early rule"}
    assert check["lifts"]["early rule"]["t_decided_s"][0] < 0.9  # decided before the end
    bench_call = next(c for c in calls[0] if c.startswith("-m wiregrasp_batch bench "))
    code, _, err = run_cli(capsys, *bench_call.split()[2:])  # the bench as the script runs it
    assert code == 0, err
    doc = json.loads((tmp_path / "out0" / "bench" / "bench.json").read_text())
    rules = doc["parts"][0]["end_to_end_rules"]
    assert set(rules) == {"early", "mujoco", "full_lift"}
    assert rules["early"]["n_combinations"] == rules["full_lift"]["n_combinations"] == 6
    assert rules["mujoco"]["n_combinations"] == 3 and rules["mujoco"]["backend"] == "mujoco"
    assert rules["full_lift"]["verdicts_equal_to_early"] == 1.0
    assert rules["full_lift"]["early_successes_failing"] == 0
    assert all(r["grasps_per_s"] > 0 for r in rules.values())
    assert "--full-lift" in (tmp_path / "out0" / "bench" / "bench.md").read_text()

    # the sweep row as the script runs it, then its rates side by side
    spec = importlib.util.spec_from_file_location("sweep_rate", os.path.join(
        root, "scripts", "sweep_rate.py"))
    sweep_rate = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep_rate)
    for call in calls[0]:
        if call.startswith("-m wiregrasp_batch sweep "):
            code, _, err = run_cli(capsys, *call.split()[2:])
            assert code == 0, err
    sw = tmp_path / "out0" / "sweep"
    assert sweep_rate.main([str(sw)]) == 0
    table = capsys.readouterr().out
    doc = json.loads((sw / "sweep_rate.json").read_text())
    assert doc["missing"] == [] and set(doc["phases"]) == {"cold", "warm"}
    for phase in doc["phases"].values():
        assert set(phase["configs"]) == {"parts", "angle_block_flat"}
        assert phase["total"]["parts_done"] == 2 and phase["total"]["grasps"] == 8
        assert 0 < phase["total"]["validating_share"] <= phase["total"]["busy_share"] <= 1
        assert phase["total"]["parts_per_hour"] > 0 and phase["total"]["grasps_per_s"] > 0
    assert "| warm | total | 2 |" in table and "unfinished" not in table
    # a sweep killed before its end: its figures so far, said to be unfinished
    path = sw / "warm" / "parts" / "sweep.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "finished_at": None}))
    assert sweep_rate.main([str(sw)]) == 0
    assert "| warm | parts (unfinished) | 1 |" in capsys.readouterr().out
    assert sweep_rate.main([str(tmp_path / "out1" / "sweep")]) == 1  # recorded, never run
    capsys.readouterr()


def feed(tracker, bounds, t, pos, quat, vel):
    """Chunks ``bounds`` of the trajectories into ``tracker``, a world jumping over its steady
    rise no longer fed (the backend would continue it elsewhere). Returns each world's jump
    step (-1: none)."""
    jumped = np.full(len(pos), -1)
    bed = loads(pos)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        live = np.flatnonzero(jumped < 0)
        tracker.update(t[a:b], pos[live, a:b], quat[live, a:b], vel[live, a:b], None,
                       bed[live, a:b], worlds=live)
        hit = live[tracker.jump_at[live] >= 0]
        jumped[hit] = a + tracker.jump_at[hit]
    return jumped


@pytest.mark.parametrize("seed", [0, 1])
def test_the_tracker_applies_the_rule_as_the_kernel_does_step_by_step(seed):
    """Random lifts around the tolerances (noise in position, orientation and speed, slow
    drifts, speed spikes, a stop ahead for half of them): the tracker, which runs the windows
    event by event, decides, jumps and fails exactly where the rule applied step by step
    (verdicts.StepwiseTracker) does, and leaves every bit of the state as it does, in any
    chunking."""
    rng = np.random.default_rng(seed)
    k, nstep = 40, 700
    stop = 560
    motion = dataclasses.replace(MOTION, t_end_s=nstep * DT, stop_step=stop if seed else 0,
                                 jump_step=stop - 20 if seed else 0)
    t = (np.arange(nstep) + 1) * DT
    carried = np.maximum(motion.rise(t) - RULES.slack_m, 0.0)
    pos = np.zeros((k, nstep, 3))
    pos[..., 2] = 0.01 + carried
    vel = np.zeros((k, nstep, 6))
    vel[..., 2] = np.where(carried > 0, motion.speed(t), 0.0)
    ang = np.zeros((k, nstep))
    for w in range(k):
        a = 10 ** rng.uniform(-6.5, -4.5)  # position noise, m: around the 1e-5 tolerance
        pos[w] += rng.normal(0, a, (nstep, 3)) * (rng.random(nstep) < 0.05)[:, None]
        ang[w] = 10 ** rng.uniform(-6, -3.5) * rng.normal(size=nstep) * (rng.random(nstep) < 0.03)
        vel[w, rng.random(nstep) < 0.01, 0] += 2e-3  # speed spikes over the tolerance
        pos[w, :, 1] += rng.uniform(0, 2e-4) * np.maximum(t - 0.12, 0)  # a slow drift
        if w % 8 == 7:  # tips over, a spike just before (a window opens there, then it fails)
            s0 = int(rng.integers(300, nstep))
            ang[w, s0:] += math.radians(11.0)
            vel[w, s0 - 1, 0] += 2e-3
    quat = np.zeros((k, nstep, 4))
    quat[..., 0], quat[..., 1] = np.cos(ang / 2), np.sin(ang / 2)
    ref = StepwiseTracker(k, motion, RULES, np.zeros(k))  # the rule, one step at a time
    ref_jump = feed(ref, [0, nstep], t, pos, quat, vel)
    kinds = {"steady" if ref.steady[w] else "jump" if ref_jump[w] >= 0 else "none"
             for w in range(k)}
    assert {"none", "jump" if seed else "steady"} <= kinds  # the rule does each thing
    assert (ref.code == TILT).sum() >= 3
    for bounds in ([0, nstep], [0, 100, 200, 333, 500, 501, nstep]):
        tr = VerdictTracker(k, motion, RULES, np.zeros(k))
        jumped = feed(tr, bounds, t, pos, quat, vel)
        for w in range(k):
            assert tr.code[w] == ref.code[w], w
            assert tr.steady[w] == ref.steady[w], w
            if tr.steady[w]:
                assert tr.t_decided[w] == ref.t_decided[w], w
            assert jumped[w] == ref_jump[w], w
        same = ref if len(bounds) == 2 else StepwiseTracker(k, motion, RULES, np.zeros(k))
        if same is not ref:
            assert np.array_equal(feed(same, bounds, t, pos, quat, vel), jumped)
        for name in NAMES:  # every bit of the state, the windows' too, as the rule leaves it
            assert np.array_equal(getattr(tr, name), getattr(same, name)), name
        assert np.array_equal(tr.jump_by[jumped >= 0], same.jump_by[jumped >= 0])


# ---- a real part ----


def test_early_rule_keeps_the_verdicts_of_a_chaotic_real_part():
    """examples/angle_block.stl as printed, whose grasps tip, slide and chatter: 48 grasps
    lifted 3 s with the hooks stopping at 1.6 s (150 mm up), on MuJoCo C: the early rule's
    verdicts are the full lift's, and none of its successes fails in the full lift."""
    import os

    import wiregrasp_batch as wg
    from wiregrasp_batch.params import Config, SimParams

    path = os.path.join(os.path.dirname(__file__), "..", "examples", "angle_block.stl")
    lift = dict(backend="mujoco", lift_s=3.0, lift_height_mm=150.0, max_combinations=48)
    prep = wg.prepare(path, Config(sim=SimParams(**lift)))
    got = {}
    for early in (True, False):
        cfg = Config(sim=SimParams(early_success=early, **lift))
        got[early] = wg.validate(prep, cfg).result
    e, f = got[True], got[False]
    assert len(set(f.code.tolist())) >= 2  # not all the same verdict
    assert np.mean(e.code == f.code) >= 47 / 48
    assert not np.any((e.code == SUCCESS) & (f.code != SUCCESS))
