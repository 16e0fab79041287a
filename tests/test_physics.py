"""Physics validation on a 40 x 40 x 10 mm box whose answers are known (Warp's CPU device and
MuJoCo C): verdicts, penetration, agreement of the backends, buffers, hand-over, parking."""

import math

import numpy as np
import pytest
from helpers import SHORT, box_part, box_scene, known_grasps, known_placements, write_box

pytest.importorskip("mujoco")
wp = pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from wiregrasp_batch.params import Config, SimParams  # noqa: E402
from wiregrasp_batch.physics.validate import validate_grasps  # noqa: E402
from wiregrasp_batch.physics.verdicts import FALL, SUCCESS, TILT, UNSTABLE  # noqa: E402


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
    assert r.code[0] == SUCCESS  # inward at the midpoints: lifted level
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
    """The same verdict for each of the three grasps on both backends. The lifted and the
    never-lifted worlds follow the same path; the one-sided one tumbles (chaotic: float32
    against float64), so only its verdict is compared."""
    a, b = warp_cpu.result, mujoco_c.result
    assert a.code.tolist() == b.code.tolist()
    for w in (0, 2):
        assert abs(a.rise_m[w] - b.rise_m[w]) < 0.05e-3
        assert abs(a.max_tilt_rad[w] - b.max_tilt_rad[w]) < math.radians(0.1)
        assert abs(a.max_slip_m[w] - b.max_slip_m[w]) < 0.05e-3


def test_same_run_twice_gives_identical_results(warp_cpu):
    """Warp's CPU device repeats a validation bit for bit: every per-grasp result array."""
    from wiregrasp_batch.physics.types import RESULT_FIELDS

    again = run("cpu", known_grasps())
    for name in RESULT_FIELDS:
        assert np.array_equal(getattr(again.result, name), getattr(warp_cpu.result, name),
                              equal_nan=True), name
    assert again.result.counts == warp_cpu.result.counts


def test_tiny_contact_buffer_is_detected_and_never_passes():
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses, cfg, lift = box_scene("cpu")
    batch = WarpBatch(lift, poses.xy_m, poses.yaw_rad, "cpu", (1, 3))
    res = batch.run(cfg.sim.nstep)
    assert batch.overflowed()
    assert res.untrusted.all() and np.all(res.code == UNSTABLE)
    assert res.counts["success"] == 0 and res.counts["unstable"] == 3


def lift_with_wire_solref(backend, solref):
    """The box's known grasps lifted with the wires' contact solref replaced (the wire's
    parameters win the contact), on MuJoCo C or Warp CPU."""
    from wiregrasp_batch.physics.mujoco_c import run_mujoco
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses, cfg, lift = box_scene(backend)
    mjm, info = lift.mjm, lift.info
    wires = np.flatnonzero((mjm.geom_contype == 1) & (mjm.geom_conaffinity == 0))
    assert sorted(wires) == sorted(info.wire_geoms) and len(wires) == 8
    mjm.geom_priority[wires] = 1
    mjm.geom_solref[wires] = solref
    if backend == "mujoco":
        return run_mujoco(lift, poses.xy_m, poses.yaw_rad, cfg.sim.nstep, nthread=2)
    return WarpBatch(lift, poses.xy_m, poses.yaw_rad, "cpu", (64, 192)).run(cfg.sim.nstep)


@pytest.mark.parametrize("backend", ["mujoco", "cpu"])
def test_part_sunk_deeper_into_a_wire_than_it_is_thick_is_never_a_success(backend):
    """Wire contacts made soft (time constant 40 ms) let the part sink ~3 mm into the tips that
    carry it level: without the penetration check it would rise with them and pass. It is
    unstable at the step it sinks past the wire's thickness (untrusted, decided there, not
    simulated on), before it rose a millimetre; the grasp whose wires never touch the part
    stays a trusted fall."""
    res = lift_with_wire_solref(backend, (0.04, 1.0))
    assert 0.8e-3 < res.pen_wire_m[0] < 0.85e-3 and res.rise_m[0] < 1e-3  # decided as it sank
    assert res.untrusted[0] and res.code[0] == UNSTABLE and res.counts["success"] == 0
    assert res.t_fail_s[0] < 0.2  # not at the lift's end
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
    assert v.result.code[0] == SUCCESS and not v.result.untrusted.any()


def test_mujoco_c_results_do_not_depend_on_the_thread_count():
    """Worlds are rolled out in time chunks over a thread pool, each carrying its own solver
    warm start across chunks: 1 thread and 3 give the same bits."""
    from wiregrasp_batch.physics.mujoco_c import run_mujoco

    poses, cfg, lift = box_scene("mujoco")  # 600 steps: two rollout chunks
    a, b = (run_mujoco(lift, poses.xy_m, poses.yaw_rad, cfg.sim.nstep, nthread=k,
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

    poses, cfg, lift = box_scene("cpu")
    b = WarpBatch(lift, poses.xy_m, poses.yaw_rad, "cpu", (64, 192))
    res = b.run(cfg.sim.nstep, handover_live=handover_live)
    assert b.live is not None and len(b.live.worlds) <= handover_live
    assert np.all((1 < b.live.step) & (b.live.step < cfg.sim.nstep))  # each world's
    if handover_live == 1:
        assert b.live.worlds.tolist() == [0]
    res = finish_on_cpu(res, b.live, lift, poses, cfg.sim.nstep, 2)
    ref = warp_cpu.result
    assert res.code.tolist() == ref.code.tolist() == [SUCCESS, res.code[1], FALL]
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

    poses, cfg, lift = box_scene("cpu")
    xy, yaw = poses.xy_m[1:], poses.yaw_rad[1:]  # one-sided and outward: both fail early
    out = {}
    for retire in (True, False):
        b = WarpBatch(lift, xy, yaw, "cpu", (64, 192), retire=retire)
        out[retire] = (b.run(cfg.sim.nstep), b.steps_done)
    (a, na), (k, nk) = out[True], out[False]
    last = int(round(a.t_fail_s.max() / cfg.sim.timestep_s))  # the step the last one failed at
    assert nk == cfg.sim.nstep and last <= na <= last + 2 < nk
    assert np.all(a.code != SUCCESS) and np.array_equal(a.code, k.code)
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

    poses, cfg, lift = box_scene(backend)
    out = {}
    for retire in (False, True):
        if backend == "mujoco":
            out[retire] = run_mujoco(lift, poses.xy_m, poses.yaw_rad, cfg.sim.nstep, nthread=2,
                                     retire=retire)
            continue
        b = WarpBatch(lift, poses.xy_m, poses.yaw_rad, "cpu", (64, 192), retire=retire)
        out[retire] = b.run(cfg.sim.nstep)
        z = b.d.qpos.numpy()[:, lift.info.part_qposadr + 2]
        failed = out[retire].code != SUCCESS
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


def test_deterministic_mode_reaches_every_model_stepped(warp_cpu, monkeypatch):
    """--deterministic goes from the options through validate to mujoco_warp: every model
    stepped (the settling world's and the pool's) is in its deterministic mode, and without
    the option none is; Warp's CPU device repeats its answers bit for bit either way."""
    import mujoco_warp as mjw

    from wiregrasp_batch.physics import warp_batch
    from wiregrasp_batch.physics.types import RESULT_FIELDS

    modes = []
    real = warp_batch.mjw.step

    def step(m, d):
        modes.append(int(m.opt.deterministic))
        return real(m, d)

    monkeypatch.setattr(warp_batch.mjw, "step", step)
    v = run("cpu", known_grasps(), deterministic=True)
    stepped, modes[:] = set(modes), []
    run("cpu", known_grasps())
    assert stepped == {int(mjw.DeterminismType.ALL)} and set(modes) == {0}
    for name in RESULT_FIELDS:
        assert np.array_equal(getattr(v.result, name), getattr(warp_cpu.result, name),
                              equal_nan=True), name


def test_public_api_plans_prepares_and_validates_the_box(tmp_path, mujoco_c):
    """What a script does with ``import wiregrasp_batch as wg``: plan, prepare (a seeded subset
    of the plan's quadruples, or given placements) and validate. The known grasps given as
    placements get the answers of ``validate_grasps`` on the same backend."""
    import wiregrasp_batch as wg

    assert all(hasattr(wg, name) for name in wg.__all__)
    stl = write_box(tmp_path)
    config = wg.Config(plan=wg.PlanParams(units="mm", bitmap_size_px=1000),
                       sim=wg.SimParams(backend="mujoco", max_combinations=3, **SHORT))
    raw, plan = wg.plan(stl, config)
    assert len(plan.candidates.xy_m) == 81 and len(plan.quadruples) > 3
    prepared = wg.prepare(stl, config)
    assert isinstance(prepared, wg.Prepared) and prepared.sha256 == raw.sha256
    assert prepared.n_grasps == 3 and prepared.n_valid == len(plan.quadruples)
    assert {tuple(q) for q in prepared.indices} <= {tuple(q) for q in plan.quadruples}
    assert prepared.pieces  # decomposed
    again = wg.prepare(stl, config, decompose=False)  # the same seeded subset, no pieces
    assert np.array_equal(again.indices, prepared.indices) and again.pieces is None
    v = wg.validate(prepared, config)
    assert v.backend == "mujoco" and len(v.result.code) == 3
    assert v.result.counts == wg.count_verdicts(v.result.code)

    given = wg.prepare(stl, config, placements=known_placements())
    assert given.n_grasps == 3 and given.indices is None and given.plan is None
    g = wg.validate(given, config)
    ref = mujoco_c.result
    assert g.result.code.tolist() == ref.code.tolist()
    assert g.result.code[0] == wg.Verdict.SUCCESS and g.result.code[2] == wg.Verdict.FALL
    assert np.allclose(g.result.rise_m, ref.rise_m, atol=1e-9)


def test_a_pool_the_device_cannot_allocate_is_halved(warp_cpu, monkeypatch):
    """Where the device fails to allocate a pool (deterministic mode's workspace, another
    process on the GPU), the pool is halved until it fits, with a note, and gives the verdicts
    of the pool that fitted at once."""
    from wiregrasp_batch.physics import warp_batch

    real = warp_batch.WarpBatch.run

    def run_small_only(self, *a, **k):
        if self.nworld > 1:
            raise RuntimeError(f"Failed to allocate 237666303 bytes on device 'cuda:0' "
                               f"({self.nworld} worlds)")
        return real(self, *a, **k)

    monkeypatch.setattr(warp_batch.WarpBatch, "run", run_small_only)
    v = run("cpu", known_grasps(), max_worlds=4)
    assert v.result.code.tolist() == warp_cpu.result.code.tolist()
    said = [n for n in v.notes if "could not allocate" in n]
    assert len(said) == 1 and "a pool of 3 worlds" in said[0] and said[0].endswith("a pool of 1")
