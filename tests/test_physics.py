"""Physics validation on a 40 x 40 x 10 mm box whose answers are known (CPU fallback)."""

import json
import math

import numpy as np
import pytest
import shapes

pytest.importorskip("mujoco")
wp = pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from wiregrasp_batch.cli import main  # noqa: E402
from wiregrasp_batch.params import Config, SimParams  # noqa: E402
from wiregrasp_batch.physics.validate import validate_grasps  # noqa: E402
from wiregrasp_batch.physics.verdicts import (  # noqa: E402
    FALL,
    NONE,
    TILT,
    UNSTABLE,
    VerdictParams,
    VerdictTracker,
    final_verdicts,
)
from wiregrasp_batch.planning.hooks import HookPoses  # noqa: E402
from wiregrasp_batch.planning.part import make_part  # noqa: E402

OFFSET = 1.5e-3
H = 0.020 + OFFSET
SHORT = dict(lift_s=0.3, settle_s=0.05)  # 25 mm of lift: enough to tell the verdicts apart


def box_part():
    return make_part(shapes.square(40.0, 10.0), "mm", "as-is")


def known_grasps():
    """[inward at the side midpoints, all four on one side, tips pointing outward]."""
    mid = np.array([[H, 0], [-H, 0], [0, H], [0, -H]])
    inward = np.array([np.pi, 0.0, -np.pi / 2, np.pi / 2])
    one_side = np.array([[-H, y] for y in (-0.015, -0.005, 0.005, 0.015)])
    xy = np.stack([mid, one_side, mid])
    yaw = np.stack([inward, np.zeros(4), inward + np.pi])
    return HookPoses(xy_m=xy, yaw_rad=yaw)


def run(backend, poses, **sim):
    cfg = Config(sim=SimParams(backend=backend, **{**SHORT, **sim}))
    return validate_grasps(box_part(), poses, cfg)


@pytest.fixture(scope="module")
def warp_cpu():
    return run("cpu", known_grasps())


@pytest.fixture(scope="module")
def mujoco_c():
    return run("mujoco", known_grasps())


def test_box_known_answers_warp_cpu(warp_cpu):
    r = warp_cpu.result
    assert r.code[0] == NONE  # inward at the midpoints: lifted level
    assert r.code[1] in (FALL, TILT)  # all on one side
    assert r.code[2] == FALL  # tips outward: never picked up
    assert r.rise_m[0] > 0.02 and abs(r.rise_m[2]) < 1e-3
    assert np.degrees(r.max_tilt_rad[0]) < 1.0
    assert warp_cpu.backend == "cpu" and not r.untrusted.any()


@pytest.mark.parametrize("which", ["warp_cpu", "mujoco_c"])
def test_penetration_is_measured_and_small(which, request):
    """Both backends measure it: Warp from the contacts, MuJoCo C from contact sensors."""
    r = request.getfixturevalue(which).result
    # Resting on the tips: under 10 % of the 0.8 mm wire; never through a wire.
    assert 0 < r.pen_wire_m[0] < 0.08e-3
    assert np.all(r.pen_wire_m < 0.8e-3)
    assert 0 <= r.pen_bed_m[0] < 0.08e-3


def test_warp_cpu_agrees_with_mujoco_c(warp_cpu, mujoco_c):
    a, b = warp_cpu.result, mujoco_c.result
    assert np.mean(a.code == b.code) >= 0.95
    # The lifted and the never-lifted worlds follow the same path; the one-sided one tumbles
    # (chaotic: float32 against float64), so only its verdict is compared.
    for w in (0, 2):
        assert abs(a.rise_m[w] - b.rise_m[w]) < 0.05e-3
        assert abs(a.max_tilt_rad[w] - b.max_tilt_rad[w]) < math.radians(0.1)
        assert abs(a.max_slip_m[w] - b.max_slip_m[w]) < 0.05e-3


def test_same_run_twice_gives_identical_verdicts(warp_cpu):
    again = run("cpu", known_grasps())
    assert np.array_equal(again.result.code, warp_cpu.result.code)
    assert np.allclose(again.result.max_tilt_rad, warp_cpu.result.max_tilt_rad)


def box_scene(backend):
    """(poses, config, MjModel, SceneInfo, VerdictParams) of the box and its known grasps."""
    from wiregrasp_batch.physics.scene import build_scene
    from wiregrasp_batch.physics.validate import verdict_params

    part, poses = box_part(), known_grasps()
    cfg = Config(sim=SimParams(backend=backend, **SHORT))
    pieces = [(part.vertices, part.faces.astype(np.int32))]
    mjm, info, _ = build_scene(pieces, float(part.bounds_m[0, 2]), cfg.plan, cfg.scene, cfg.sim)
    return poses, cfg, mjm, info, verdict_params(cfg, info)


def test_tiny_contact_buffer_is_detected_and_never_passes():
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses, cfg, mjm, info, vp = box_scene("cpu")
    batch = WarpBatch(mjm, info, poses.xy_m, poses.yaw_rad, vp, "cpu", nconmax=1, njmax=3)
    res = batch.run(cfg.sim.nstep)
    assert batch.overflowed()
    assert res.untrusted.all() and np.all(res.code == UNSTABLE)
    assert res.counts["success"] == 0 and res.counts["unstable"] == 3


def lift_with_wire_solref(backend, solref):
    """The box's known grasps lifted with the wires' contact solref replaced (the wire's
    parameters win the contact), on MuJoCo C or Warp CPU."""
    from wiregrasp_batch.physics.mujoco_c import run_mujoco
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses, cfg, mjm, info, vp = box_scene(backend)
    wires = np.flatnonzero((mjm.geom_contype == 1) & (mjm.geom_conaffinity == 0))
    assert sorted(wires) == sorted(info.wire_geoms) and len(wires) == 8
    mjm.geom_priority[wires] = 1
    mjm.geom_solref[wires] = solref
    if backend == "mujoco":
        return run_mujoco(mjm, info, poses.xy_m, poses.yaw_rad, vp, cfg.sim.nstep, nthread=2)
    return WarpBatch(mjm, info, poses.xy_m, poses.yaw_rad, vp, "cpu", 64, 192).run(cfg.sim.nstep)


@pytest.mark.parametrize("backend", ["mujoco", "cpu"])
def test_part_sunk_deeper_into_a_wire_than_it_is_thick_is_never_a_success(backend):
    """Wire contacts made soft (time constant 15 ms) let the part sink ~3 mm into the tips that
    carry it level: without the penetration check it would rise with them and pass. It must be
    untrusted, hence unstable; the grasp whose wires never touch the part stays a trusted fall."""
    res = lift_with_wire_solref(backend, (0.015, 1.0))
    assert res.pen_wire_m[0] > 0.8e-3 and res.rise_m[0] > 0.015  # sunk in, yet carried up
    assert res.untrusted[0] and res.code[0] == UNSTABLE and res.counts["success"] == 0
    assert res.code[2] == FALL and not res.untrusted[2]


@pytest.mark.parametrize("backend", ["mujoco", "cpu"])
def test_part_thrown_by_over_stiff_contacts_is_unstable(backend):
    """Wire contacts made absurdly stiff (direct stiffness 1e8 N/m per kg) inject energy: the
    part shoots up off the wires. That must be unstable, never a success; the grasp whose
    wires never touch the part stays a fall."""
    res = lift_with_wire_solref(backend, (-1e8, -1.0))  # direct stiffness and damping
    assert res.code[0] == UNSTABLE and res.code[2] == FALL
    assert res.counts["success"] == 0


def test_overflow_reruns_with_larger_buffers():
    v = run("cpu", known_grasps(), nconmax=4, njmax=12)
    assert any("overflow" in n for n in v.notes)
    assert v.result.code[0] == NONE and not v.result.untrusted.any()


# ---- kernels against the NumPy reference, on synthetic trajectories ----

VP = VerdictParams(settle_s=0.05, lift_speed_m_s=0.1, lift_height_m=0.8, slack_m=0.5e-3,
                   fall_m=5e-3, tilt_rad=math.radians(10), max_speed_m_s=20.0)


def synthetic(nworld=7, nstep=400, dt=0.0005, seed=3):
    """Part trajectories: follows the wires, slips, tilts, blows up, never lifted, noisy,
    thrown up off the wires."""
    rng = np.random.default_rng(seed)
    t = (np.arange(nstep) + 1) * dt
    rise = np.clip(VP.lift_speed_m_s * (t - VP.settle_s), 0, VP.lift_height_m)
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
    return t, pos, quat, vel


def test_verdict_kernel_matches_numpy_reference():
    from wiregrasp_batch.kernels import lift
    from wiregrasp_batch.physics.warp_batch import verdict_inputs

    t, pos, quat, vel = synthetic()
    nworld, nstep = pos.shape[:2]
    wire_z0 = np.zeros(nworld)
    ref = VerdictTracker(nworld, VP, wire_z0)
    ref.update(t, pos, quat, vel)
    with wp.ScopedDevice("cpu"):
        z = lambda dtype=float: wp.zeros(nworld, dtype=dtype)  # noqa: E731
        code, t_fail, mtilt, mslip, rrel, rz, rise = z(int), z(), z(), z(), z(), z(), z()
        rq = wp.array(np.tile([1, 0, 0, 0], (nworld, 1)).astype(np.float32), dtype=wp.vec4)
        qpos = wp.zeros((nworld, 7), dtype=float)
        qvel = wp.zeros((nworld, 6), dtype=float)
        time = wp.zeros(nworld, dtype=float)
        wz0 = wp.array(wire_z0.astype(np.float32), dtype=float)
        d_overflow, overflow = z(int), z(int)
        steady, t_dec, win_n = z(int), z(), wp.full(nworld, -1, dtype=int)
        win_pos = wp.zeros(nworld, dtype=wp.vec3)
        win_q, win_max = wp.zeros(nworld, dtype=wp.vec4), wp.zeros(nworld, dtype=wp.vec4)
        step = z(int)
        for s in range(nstep):
            qpos.assign(np.concatenate([pos[:, s], quat[:, s]], axis=1).astype(np.float32))
            qvel.assign(vel[:, s].astype(np.float32))
            time.assign(np.full(nworld, t[s], np.float32))
            # world 4 overflows from the start; world 1 only at the last step, after its fall
            d_overflow.assign(np.array([0, 8 * (s == nstep - 1), 0, 0, 8, 0, 0], np.int32))
            wp.launch(lift.verdict_step, dim=nworld,
                      inputs=[0, 0, *verdict_inputs(VP, nstep), time, qpos, qvel, wz0, d_overflow],
                      outputs=[code, t_fail, mtilt, mslip, rrel, rz, rq, rise, overflow, steady,
                               t_dec, win_n, win_pos, win_q, win_max, step])
        counts = wp.zeros(4, dtype=int)
        untrusted = z(int)
        t_end = float(t[-1])
        min_rise = 0.5 * float(np.clip(VP.lift_speed_m_s * (t_end - VP.settle_s), 0, 0.8))
        pen = wp.array(np.array([0, 0, 0, 0, 0, 1e-3, 0], np.float32), dtype=float)  # world 5 deep
        k_code_pre = code.numpy().copy()
        # overflow bits and metrics are frozen at the failure: world 1's late overflow is not
        # seen, world 2's tilt stops at the step that crossed 10 degrees (of its 20)
        assert overflow.numpy().tolist() == [0, 0, 0, 0, 8, 0, 0]
        step_deg = 20.0 / (nstep - 1)
        assert 10.0 < math.degrees(mtilt.numpy()[2]) <= 10.0 + step_deg + 1e-3
        # each world's grasp collected (world w runs grasp w): final verdicts per grasp
        slot, res = wp.array(np.arange(nworld, dtype=np.int32)), [z(int), z(), z(), z(), z(),
                                                                  z(), z(), z(), untrusted, z(int)]
        wp.launch(lift.collect, dim=nworld,
                  inputs=[nworld, nstep, 1, 0, t_end, min_rise, 0.8e-3, 8, code, steady, step,
                          t_fail, t_dec, mtilt, mslip, rise, z(), pen, overflow],
                  outputs=[slot, z(int), *res, counts, wp.zeros(2, dtype=int)])
        code = res[0]
    assert np.array_equal(k_code_pre, ref.code)
    assert k_code_pre.tolist() == [NONE, FALL, TILT, UNSTABLE, FALL, NONE, UNSTABLE]
    assert np.allclose(mtilt.numpy(), ref.max_tilt, atol=1e-4)
    assert np.allclose(mslip.numpy(), ref.max_slip, atol=2e-6)
    assert np.allclose(rise.numpy(), ref.rise, atol=2e-6)
    fail = ref.code != NONE
    assert np.allclose(t_fail.numpy()[fail], ref.t_fail[fail], atol=1e-6)
    ref_code, _ = final_verdicts(ref.code, ref.t_fail, ref.rise, t_end, VP,
                                 untrusted=np.array([0, 0, 0, 0, 1, 1, 0], bool))
    assert np.array_equal(code.numpy(), ref_code)
    assert code.numpy().tolist() == [NONE, FALL, TILT, UNSTABLE, UNSTABLE, UNSTABLE,
                                     UNSTABLE]
    assert counts.numpy().tolist() == np.bincount(ref_code, minlength=4).tolist()


def test_not_lifted_is_a_fall_in_the_reference():
    t, pos, quat, vel = synthetic()
    ref = VerdictTracker(len(pos), VP, np.zeros(len(pos)))
    # World 4 stays on the bed: its slip passes the threshold once the hooks are 5.5 mm up.
    ref.update(t, pos, quat, vel)
    assert ref.code[4] == FALL


def test_validate_command_with_grasps_json(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    g = known_grasps()
    grasps = [[{"x_m": float(g.xy_m[k, h, 0]), "y_m": float(g.xy_m[k, h, 1]),
                "dir": [math.cos(g.yaw_rad[k, h]), math.sin(g.yaw_rad[k, h])]} for h in range(4)]
              for k in range(3)]
    gj = tmp_path / "grasps.json"
    gj.write_text(json.dumps(grasps))
    out = tmp_path / "out"
    code = main(["validate", stl, "--grasps", str(gj), "--out", str(out), "--backend", "mujoco",
                 "--lift-s", "0.3", "--settle-s", "0.05", "--cache-dir", str(tmp_path / "c")])
    assert code == 0
    doc = json.load(open(out / "results.json"))
    verdicts = [c["verdict"] for c in doc["combinations"]]
    assert verdicts[0] == "success" and verdicts[1] != "success" and verdicts[2] == "fall"
    s = doc["summary"]
    assert s["n_combinations"] == 3 and s["n_success"] == 1 and s["backend"] == "mujoco"
    assert (out / "scene.xml").exists() and (out / "combinations.csv").exists()
    import mujoco

    mujoco.MjModel.from_xml_path(str(out / "scene.xml"))  # the exported scene opens
    assert "success" in capsys.readouterr().out


def test_bad_grasps_json_is_one_line(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    gj = tmp_path / "g.json"
    gj.write_text('[[{"x_m": 0}]]')
    code = main(["validate", stl, "--grasps", str(gj), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "g.json" in err[0]


def test_lift_too_short_to_judge_is_rejected(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    code = main(["run", stl, "--out", str(tmp_path / "o"), "--lift-s", "0.12",
                 "--backend", "mujoco"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--lift-s" in err[0]


def test_run_command_on_a_box_reports_the_subset(tmp_path, capsys):
    """`run` end to end (default backend, short lift): plans a box, validates a seeded subset,
    writes results whose summary says how many of the valid quadruples were validated. The
    default backend is CUDA where there is a GPU, else MuJoCo C on all cores."""
    stl = tmp_path / "box.stl"
    shapes.write_binary_stl(stl, shapes.square(40.0, 10.0))
    out = tmp_path / "o"
    code = main(["run", str(stl), "--out", str(out), "--lift-s", "0.3",
                 "--settle-s", "0.05", "--max-combinations", "3"])
    printed = capsys.readouterr().out
    assert code == 0
    s = json.loads((out / "results.json").read_text())["summary"]
    assert s["n_combinations"] == 3 and s["n_valid_combinations"] > 3
    assert f"{s['n_valid_combinations']} (3 validated" in printed
    assert s["n_success"] + s["n_fall"] + s["n_tilt"] + s["n_unstable"] == 3
    # auto: MuJoCo C without a GPU, and with one for a batch this small (--cpu-tail-worlds)
    assert s["backend"] == "mujoco"


def test_mujoco_c_results_do_not_depend_on_the_thread_count():
    """Worlds are rolled out in time chunks over a thread pool, each carrying its own solver
    warm start across chunks: 1 thread and 3 give the same bits."""
    from wiregrasp_batch.physics.mujoco_c import run_mujoco

    poses, cfg, mjm, info, vp = box_scene("mujoco")  # 600 steps: two rollout chunks
    a, b = (run_mujoco(mjm, info, poses.xy_m, poses.yaw_rad, vp, cfg.sim.nstep, nthread=k,
                       retire=False) for k in (1, 3))
    for name in ("code", "t_fail_s", "max_tilt_rad", "max_slip_m", "rise_m", "pen_wire_m"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("handover_live", [1, 3])
def test_handing_the_undecided_worlds_to_mujoco_c_keeps_the_answers(warp_cpu, handover_live):
    """The GPU's tail hand-over (--cpu-tail-worlds), run here from Warp CPU: the batch stops
    once at most N worlds are undecided and MuJoCo C finishes them from their state. N = 3:
    all three, two steps in; N = 1: the lifted one, after the other two failed. The answers and
    the metrics are those of the run that never hands over."""
    from wiregrasp_batch.physics.backends import finish_on_cpu
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses, cfg, mjm, info, vp = box_scene("cpu")
    b = WarpBatch(mjm, info, poses.xy_m, poses.yaw_rad, vp, "cpu", 64, 192)
    res = b.run(cfg.sim.nstep, handover_live=handover_live)
    assert b.live is not None and len(b.live.worlds) <= handover_live
    assert np.all((1 < b.live.step) & (b.live.step < cfg.sim.nstep // 2))  # each world's
    if handover_live == 1:
        assert b.live.worlds.tolist() == [0]
    res = finish_on_cpu(res, b.live, mjm, info, poses.xy_m, poses.yaw_rad, vp,
                         cfg.sim.nstep, 2)
    ref = warp_cpu.result
    assert res.code.tolist() == ref.code.tolist() == [NONE, res.code[1], FALL]
    assert res.counts == ref.counts
    assert abs(res.rise_m[0] - ref.rise_m[0]) < 0.05e-3
    assert abs(res.max_tilt_rad[0] - ref.max_tilt_rad[0]) < math.radians(0.1)
    assert 0 < res.pen_wire_m[0] < 0.08e-3 and not res.untrusted.any()
    if handover_live == 1:  # the failed worlds' outcome is the GPU side's, untouched
        assert np.allclose(res.t_fail_s[1:], ref.t_fail_s[1:])


def test_batch_stops_once_every_verdict_is_decided():
    """Only failing grasps: with failed worlds retired the batch stops stepping once the last
    one failed, with the verdicts, times and metrics of the run that steps to the end."""
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses, cfg, mjm, info, vp = box_scene("cpu")
    xy, yaw = poses.xy_m[1:], poses.yaw_rad[1:]  # one-sided and outward: both fail early
    out = {}
    for retire in (True, False):
        b = WarpBatch(mjm, info, xy, yaw, vp, "cpu", 64, 192, retire=retire)
        out[retire] = (b.run(cfg.sim.nstep), b.steps_done)
    (a, na), (k, nk) = out[True], out[False]
    assert nk == cfg.sim.nstep and na < cfg.sim.nstep // 2
    assert np.all(a.code != NONE) and np.array_equal(a.code, k.code)
    assert np.allclose(a.t_fail_s, k.t_fail_s) and np.allclose(a.max_tilt_rad, k.max_tilt_rad)


def test_validate_finishes_each_batch_tail_on_mujoco_c(warp_cpu, monkeypatch):
    """validate's hand-over (what `auto` does on a GPU), run here on Warp CPU: the three
    grasps stream through a pool of two worlds, and once the queue is empty its last running
    grasp finishes on MuJoCo C; the results come back in input order with the known answers."""
    from wiregrasp_batch.physics import backends

    monkeypatch.setattr(backends, "tail_worlds", lambda sim, backend: 1)
    v = run("cpu", known_grasps(), max_worlds=2, gpu_min_worlds=0)
    ref = warp_cpu.result
    assert v.backend == "cpu+mujoco" and "tail on MuJoCo C" in v.device
    assert sum("finished on MuJoCo C" in n for n in v.notes) == 1  # one pool, one tail
    assert v.result.code.tolist() == ref.code.tolist()
    assert v.result.counts == ref.counts
    assert abs(v.result.rise_m[0] - ref.rise_m[0]) < 0.05e-3
    assert not v.result.untrusted.any()


@pytest.mark.parametrize("backend", ["cpu", "mujoco"])
def test_retiring_failed_worlds_changes_no_verdict(backend):
    """Failed worlds are parked (their part at rest far above everything) so that they cost the
    batch nothing; every verdict and metric is the same as when they are simulated to the end,
    and only the failed worlds are parked."""
    from wiregrasp_batch.physics.mujoco_c import run_mujoco
    from wiregrasp_batch.physics.verdicts import PARK_Z_M
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses, cfg, mjm, info, vp = box_scene(backend)
    out = {}
    for retire in (False, True):
        if backend == "mujoco":
            out[retire] = run_mujoco(mjm, info, poses.xy_m, poses.yaw_rad, vp, cfg.sim.nstep,
                                     nthread=2, retire=retire)
            continue
        b = WarpBatch(mjm, info, poses.xy_m, poses.yaw_rad, vp, "cpu", 64, 192, retire=retire)
        out[retire] = b.run(cfg.sim.nstep)
        z = b.d.qpos.numpy()[:, info.part_qposadr + 2]
        failed = out[retire].code != NONE
        assert failed.tolist() == [False, True, True]
        assert np.allclose(z[failed], PARK_Z_M) == retire and np.all(z[~failed] < 1.0)
    a, b = out[False], out[True]
    assert np.array_equal(a.code, b.code)
    assert np.allclose(a.t_fail_s, b.t_fail_s)
    assert np.allclose(a.max_tilt_rad, b.max_tilt_rad) and np.allclose(a.max_slip_m, b.max_slip_m)
    assert np.allclose(a.rise_m, b.rise_m)
    if backend == "cpu":
        assert np.allclose(a.pen_wire_m, b.pen_wire_m) and np.allclose(a.pen_bed_m, b.pen_bed_m)


def test_auto_runs_small_batches_on_mujoco_c_from_the_start():
    """`auto` on a GPU: a batch of at most 64 combinations per core (the crossover measured on
    a 16-core H100 host) or --cpu-tail-worlds runs on MuJoCo C; larger ones start on the GPU;
    --gpu-min-worlds 0 or --cpu-tail-worlds 0 keep them there, and explicit backends are
    never moved."""
    import dataclasses

    from wiregrasp_batch.physics.backends import starts_on_cpu

    sim = SimParams()
    assert starts_on_cpu(1024, sim, "cuda", 16) and not starts_on_cpu(1025, sim, "cuda", 16)
    assert starts_on_cpu(256, sim, "cuda", 1) and not starts_on_cpu(257, sim, "cuda", 1)
    assert not starts_on_cpu(300, dataclasses.replace(sim, gpu_min_worlds=0), "cuda", 16)
    assert starts_on_cpu(5000, dataclasses.replace(sim, gpu_min_worlds=5000), "cuda", 2)
    assert not starts_on_cpu(10, dataclasses.replace(sim, cpu_tail_worlds=0), "cuda", 16)
    assert not starts_on_cpu(10, dataclasses.replace(sim, backend="cuda"), "cuda", 16)


def test_deterministic_batches_fit_warps_array_cap(warp_cpu, monkeypatch):
    """Deterministic mode needs a sort workspace that grows with worlds x constraint rows and
    failed past 2 GiB on an H100 (16384 worlds x 144 rows); validate splits such runs into
    batches that fit, with a note, and the answers stay the known ones."""
    from wiregrasp_batch.physics import backends

    assert backends.deterministic_max_worlds(144) < 16384
    for njmax in (144, 576, 4000):
        n = backends.deterministic_max_worlds(njmax)
        assert n * njmax * backends.DET_BYTES_PER_WORLD_ROW < 2 ** 31
    monkeypatch.setattr(backends, "DET_BYTES_PER_WORLD_ROW", 2 ** 31)  # one world a batch
    v = run("cpu", known_grasps(), deterministic=True)
    assert any("--deterministic: a pool of 1 worlds" in n for n in v.notes)
    assert v.result.code.tolist() == warp_cpu.result.code.tolist()
    assert abs(v.result.rise_m[0] - warp_cpu.result.rise_m[0]) < 0.05e-3


def test_deterministic_mode_reaches_the_model_and_keeps_the_answers(warp_cpu):
    """--deterministic turns on mujoco_warp's sorted contacts and canonical rows; on the box it
    gives the known answers of the default mode (Warp CPU is deterministic either way)."""
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses, cfg, mjm, info, vp = box_scene("cpu")
    b = WarpBatch(mjm, info, poses.xy_m, poses.yaw_rad, vp, "cpu", 64, 192, deterministic=True)
    assert b.m.opt.deterministic == 7  # mjw.DeterminismType.ALL
    res = b.run(cfg.sim.nstep)
    assert np.array_equal(res.code, warp_cpu.result.code)
    assert abs(res.rise_m[0] - warp_cpu.result.rise_m[0]) < 0.05e-3
