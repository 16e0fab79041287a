"""The ranking: perturbed trials of grasps on a 40 x 40 x 10 mm box whose answers are known."""

import dataclasses
import json
import math
import sqlite3

import numpy as np
import pytest
import shapes

pytest.importorskip("mujoco")

from wiregrasp_batch.cli import main  # noqa: E402
from wiregrasp_batch.params import Config, SimParams, TrialParams  # noqa: E402
from wiregrasp_batch.physics import ranking, trials  # noqa: E402
from wiregrasp_batch.physics.validate import validate_grasps  # noqa: E402
from wiregrasp_batch.physics.verdicts import FALL, SUCCESS  # noqa: E402
from wiregrasp_batch.pipeline import Prepared, rank  # noqa: E402
from wiregrasp_batch.planning.hooks import HookPoses  # noqa: E402
from wiregrasp_batch.planning.part import make_part  # noqa: E402

SHORT = dict(lift_s=0.3, settle_s=0.05, lift_ramp_s=0.02)  # 23 mm of lift: enough for the verdicts
INWARD = np.array([np.pi, 0.0, -np.pi / 2, np.pi / 2])  # tips pointing at the box's centre
# Every range at zero: the nominal tip gap (0.5 mm) and friction (0.8) as one-value ranges.
ZERO = dict(hook_error_mm=0.0, tip_yaw_error_deg=0.0, part_yaw_error_deg=0.0,
            tip_gap_min_mm=0.5, tip_gap_max_mm=0.5, friction_min=0.8, friction_max=0.8,
            density_error=0.0, com_shift=0.0)


def box_part():
    return make_part(shapes.square(40.0, 10.0), "mm", "as-is")


def pinwheel(h_m, along_m=0.0):
    """Four hooks, one per side of the box, ``h_m`` from its centre and ``along_m`` along the
    side (turning the same way round), tips pointing inward. The default tip is 4.5 mm long:
    at h = 21.5 mm (the planned offset) its axis ends 3 mm under the bottom face, at 24.5 mm
    right at the edge (its rounded end 0.4 mm under it), at 24.8 mm its rounded end 0.1 mm
    under it."""
    h, o = h_m, along_m
    return np.array([[h, o], [-h, -o], [-o, h], [o, -h]])


def grasps(rows):
    """HookPoses of (h_m, along_m, tips outward) rows."""
    xy = np.stack([pinwheel(h, o) for h, o, _ in rows])
    yaw = np.stack([INWARD + (np.pi if out else 0.0) for _, _, out in rows])
    return HookPoses(xy_m=xy, yaw_rad=yaw)


def config(backend="mujoco", race=False, **trial_kw):
    """A short lift on ``backend``; the trials in one round of a fixed number unless
    ``race``."""
    return Config(sim=SimParams(backend=backend, **SHORT),
                  trials=TrialParams(race=race, **trial_kw))


def nominal_and_prepared(poses, cfg):
    part = box_part()
    pieces = [(part.vertices, part.faces.astype(np.int32))]
    nominal = validate_grasps(part, poses, cfg, pieces=pieces)
    return nominal, Prepared(path="box.stl", sha256="", part=part, poses=poses, pieces=pieces)


# --- draws and scores (pure) ---------------------------------------------------------------

def test_draws_are_seeded_in_range_and_the_same_first_trials_whatever_k():
    p = TrialParams()
    extent = np.array([0.04, 0.04, 0.01])
    a, b = trials.draw_trials(p, 8, extent), trials.draw_trials(p, 8, extent)
    four = trials.draw_trials(p, 4, extent)
    other = trials.draw_trials(dataclasses.replace(p, trial_seed=1), 8, extent)
    for f in dataclasses.fields(a):
        x = getattr(a, f.name)
        assert np.array_equal(x, getattr(b, f.name)), f.name
        assert np.array_equal(x[:4], getattr(four, f.name)), f.name
        assert not np.array_equal(x, getattr(other, f.name)), f.name
    assert a.hook_dxy_m.shape == (8, 4, 2) and a.tip_gap_m.shape == (8, 4)
    assert np.all((a.tip_gap_m >= 0.2e-3) & (a.tip_gap_m <= 1.0e-3))
    assert np.all((a.friction >= 0.5) & (a.friction <= 1.0))
    assert np.all(np.abs(a.density_scale - 1) <= 0.15)
    assert np.all(np.abs(a.com_shift_m) <= 0.02 * extent)


def test_part_yaw_turns_the_hooks_about_the_centre_of_mass():
    p = TrialParams(**{**ZERO, "part_yaw_error_deg": 5.0})
    d = trials.draw_trials(p, 3, np.ones(3))
    g = grasps([(0.0215, 0.0, False)])
    c = np.array([0.001, -0.002])
    t = trials.trial_poses(g, d, c)
    for k in range(3):
        a = -d.part_yaw_rad[k]
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        assert np.allclose(t.xy_m[k], (g.xy_m[0] - c) @ rot.T + c, atol=1e-15)
        assert np.allclose(t.yaw_rad[k], g.yaw_rad[0] + a)


def test_ranges_at_zero_give_the_nominal_grasps_bit_for_bit():
    g = grasps([(0.0215, 0.0, False), (0.024, 0.006, True)])
    d = trials.draw_trials(TrialParams(**ZERO), 5, np.full(3, 0.04))
    t = trials.trial_poses(g, d, np.array([0.003, 0.001]))
    assert np.array_equal(t.xy_m, np.repeat(g.xy_m, 5, axis=0))
    assert np.array_equal(t.yaw_rad, np.repeat(g.yaw_rad, 5, axis=0))
    v = trials.trial_variation(d, 2, 0.5e-3)
    assert np.all(v.tip_dz_m == 0) and np.all(v.friction == 0.8)
    assert np.all(v.density_scale == 1) and np.all(v.com_shift_m == 0)


def test_wilson_interval_and_ranking_order():
    lo, hi = ranking.wilson_interval([0, 4, 8], [8, 8, 8])
    assert lo == pytest.approx([0.0, 0.2152, 0.6756], abs=1e-4)
    assert hi == pytest.approx([0.3244, 0.7848, 1.0], abs=1e-4)
    # 16 trials, all successful, bound the lower end at 16 / (16 + z^2) = 0.806: 35 reach 0.9
    assert ranking.wilson_interval([16], [16])[0][0] == pytest.approx(16 / (16 + 1.96 ** 2),
                                                                      abs=1e-3)
    assert ranking.trials_for_robust() == 35
    assert ranking.wilson_interval([35], [35])[0][0] >= 0.9 > ranking.wilson_interval(
        [34], [34])[0][0]
    # by lower bound, then margin (no margin last), then index
    order = ranking.rank_order(np.array([0.5, 0.7, 0.7, 0.7, 0.1]),
                               np.array([0.9, 0.2, np.nan, 0.8, 0.99]))
    assert order.tolist() == [3, 1, 2, 0, 4]


def test_scores_count_successes_and_take_margins_over_the_successes():
    code = np.array([[SUCCESS, SUCCESS, FALL], [FALL, FALL, FALL]])
    tilt = np.radians([[1.0, 2.0, 30.0], [0.0, 0.0, 0.0]])
    slip = np.array([[1e-3, 0.5e-3, 6e-3], [6e-3, 6e-3, 6e-3]])
    s = ranking.score_trials([7, 9], code, tilt, slip, 5e-3, math.radians(10))
    assert s.successes.tolist() == [2, 0] and s.trials.tolist() == [3, 3]
    assert s.worst_slip_m[0] == 1e-3 and s.worst_tilt_rad[0] == pytest.approx(math.radians(2))
    assert s.margin[0] == pytest.approx(0.8)  # the drop: 1 mm of 5
    assert np.isnan(s.margin[1]) and s.grasp[s.order].tolist() == [7, 9]


def test_trial_parameters_key_the_sweep_but_the_listing_length_does_not():
    base = Config().params_hash()
    assert Config(trials=TrialParams(ranking_size=5)).params_hash() == base
    assert Config(trials=TrialParams(trials=16)).params_hash() != base
    assert Config(trials=TrialParams(robust_p_lower=0.8)).params_hash() != base
    assert Config(trials=TrialParams(friction_min=0.6)).params_hash() != base


def test_bad_ranges_name_their_option():
    from wiregrasp_batch.errors import ParamError

    with pytest.raises(ParamError, match="--friction-max"):
        TrialParams(friction_min=0.9, friction_max=0.6)
    with pytest.raises(ParamError, match="--trials"):
        TrialParams(trials=-1)


# --- trials in physics (MuJoCo C) ----------------------------------------------------------

def test_ranges_at_zero_reproduce_the_nominal_verdicts_exactly():
    poses = grasps([(0.0215, 0.0, False), (0.0245, 0.006, False), (0.0215, 0.0, True)])
    cfg = config(trials=3, **ZERO)
    nominal, prep = nominal_and_prepared(poses, cfg)
    assert nominal.result.code.tolist() == [SUCCESS, SUCCESS, FALL]
    rk = rank(prep, nominal, cfg, every=True)
    r, t = nominal.result, rk.validation.result
    for name in ("code", "t_fail_s", "max_tilt_rad", "max_slip_m", "rise_m", "pen_wire_m"):
        assert np.array_equal(np.repeat(getattr(r, name), 3), getattr(t, name)), name
    assert rk.scores.successes.tolist() == [3, 3, 0]


@pytest.fixture(scope="module")
def box_ranking():
    """A grasp with its tips 3 mm under the bottom face, one whose tips' rounded ends reach
    0.1 mm under the edges (nominally a success) and one with its tips pointing outward (a
    fall), 8 trials."""
    poses = grasps([(0.0215, 0.0, False), (0.0248, 0.0, False), (0.0215, 0.0, True)])
    cfg = config(trials=8)
    nominal, prep = nominal_and_prepared(poses, cfg)
    return nominal, rank(prep, nominal, cfg, every=True)


def test_tips_well_under_the_part_rank_above_tips_at_its_edge(box_ranking):
    nominal, rk = box_ranking
    s = rk.scores
    assert nominal.result.code.tolist() == [SUCCESS, SUCCESS, FALL]
    assert s.grasp[s.order].tolist() == [0, 1, 2]
    assert s.successes[0] == 8
    assert 0 < s.successes[1] < 8  # the errors push the edge grasp's tips off the part
    assert s.margin[0] > 0.5


def test_a_grasp_failing_nominally_gets_a_low_probability(box_ranking):
    s = box_ranking[1].scores
    assert s.successes[2] == 0 and s.p_upper[2] < 0.35 and np.isnan(s.margin[2])


@pytest.fixture(scope="module")
def two_seeds():
    """24 grasps from well inside to past the edge, 6 trials each, two trial seeds."""
    rows = [(h, o, False) for h in (0.0215, 0.0235, 0.024, 0.0243, 0.0245, 0.0247, 0.025, 0.0255)
            for o in (0.0, 0.006, 0.012)]
    poses = grasps(rows)
    cfg = config(trials=6)
    nominal, prep = nominal_and_prepared(poses, cfg)
    runs = [rank(prep, nominal, dataclasses.replace(cfg, trials=dataclasses.replace(
        cfg.trials, trial_seed=seed)), every=True) for seed in (0, 1)]
    return prep, nominal, cfg, runs


def test_two_seeds_agree_within_their_intervals(two_seeds):
    _, _, _, (a, b) = two_seeds
    sa, sb = a.scores, b.scores
    agree = (sa.p_lower <= sb.p_upper) & (sb.p_lower <= sa.p_upper)
    assert agree.mean() >= 0.95
    # The seeds drew different trials, and the set is not trivially all-or-nothing.
    assert not np.array_equal(a.validation.result.max_tilt_rad, b.validation.result.max_tilt_rad)
    assert ((sa.successes > 0) & (sa.successes < 6)).sum() >= 4


def test_same_seed_same_bits_whatever_else_is_ranked(two_seeds):
    """A grasp's trials are its own (common random numbers): ranking 3 of the 24 again with
    the same seed gives their scores and trials bit for bit."""
    prep, nominal, cfg, (a, _) = two_seeds
    pick = np.array([3, 10, 17])
    sub = dataclasses.replace(prep, poses=HookPoses(prep.poses.xy_m[pick],
                                                    prep.poses.yaw_rad[pick]))
    again = rank(sub, nominal_subset(nominal, pick), cfg, every=True)
    for name in ("successes", "p", "p_lower", "p_upper", "margin"):
        x, y = getattr(a.scores, name)[pick], getattr(again.scores, name)
        assert np.array_equal(x, y, equal_nan=True), name
    w = (pick[:, None] * 6 + np.arange(6)).ravel()
    for name in ("code", "max_tilt_rad", "max_slip_m", "rise_m"):
        assert np.array_equal(getattr(a.validation.result, name)[w],
                              getattr(again.validation.result, name)), name


def nominal_subset(nominal, pick):
    """A Validation of some of the nominal grasps (for ``rank``: the scene and results)."""
    r = nominal.result
    res = dataclasses.replace(r, **{n: getattr(r, n)[pick] for n in (
        "code", "t_fail_s", "max_tilt_rad", "max_slip_m", "rise_m", "pen_wire_m", "pen_bed_m",
        "untrusted")})
    return dataclasses.replace(nominal, result=res)


def test_run_ranks_only_the_top_nominal_successes():
    poses = grasps([(0.0215, 0.0, True), (0.0245, 0.0, False), (0.0215, 0.0, False),
                    (0.0235, 0.006, False)])
    cfg = config(trials=2, rank_top=2)
    nominal, prep = nominal_and_prepared(poses, cfg)
    r = nominal.result
    assert r.code.tolist() == [FALL, SUCCESS, SUCCESS, SUCCESS]
    want = ranking.nominal_candidates(r.code, r.max_tilt_rad, r.max_slip_m, 5e-3,
                                      math.radians(10), 2)
    rk = rank(prep, nominal, cfg)
    assert sorted(rk.scores.grasp.tolist()) == sorted(want.tolist()) and 0 not in want
    assert len(rk.validation.result.code) == 4


# --- Warp CPU ------------------------------------------------------------------------------

def test_warp_cpu_trials_repeat_bit_for_bit_and_agree_with_mujoco_c():
    """The per-world model fields on Warp's CPU device: each world holds its own friction,
    mass, inertia, centre of mass and tip height; zero ranges give the nominal verdicts; a seed
    repeats bit for bit; the trials match MuJoCo C's on the same worlds."""
    pytest.importorskip("mujoco_warp")
    from wiregrasp_batch.physics.scene import buffer_sizes
    from wiregrasp_batch.physics.types import Lift
    from wiregrasp_batch.physics.variations import variation_fields
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses = grasps([(0.0215, 0.0, False), (0.0245, 0.0, False), (0.0215, 0.0, True)])
    cfg = config("cpu", trials=4)
    nominal, prep = nominal_and_prepared(poses, cfg)
    d = trials.draw_trials(cfg.trials, 4, np.full(3, 0.04))
    var = trials.trial_variation(d, 1, 0.5e-3)
    mjm, info = nominal.mjm, nominal.info
    xy, yaw = (np.repeat(a[:1], 4, axis=0) for a in (poses.xy_m, poses.yaw_rad))
    batch = WarpBatch(Lift.of(cfg, mjm, info), xy, yaw, "cpu", buffer_sizes(info, cfg.sim),
                      variation=var)
    for name, want in variation_fields(mjm, info, var).items():
        assert np.array_equal(getattr(batch.m, name).numpy(), want.astype(np.float32)), name
    assert np.allclose(batch.d.mocap_pos.numpy()[:, :, 2], info.tip_z_m + var.tip_dz_m)

    zero = rank(prep, nominal, config("cpu", trials=2, **ZERO), every=True)
    for name in ("code", "max_tilt_rad", "max_slip_m", "rise_m"):
        assert np.array_equal(np.repeat(getattr(nominal.result, name), 2),
                              getattr(zero.validation.result, name)), name
    a, b = (rank(prep, nominal, cfg, every=True) for _ in range(2))
    assert a.validation.backend == "cpu"
    for name in ("code", "max_tilt_rad", "max_slip_m", "rise_m", "pen_wire_m"):
        assert np.array_equal(getattr(a.validation.result, name),
                              getattr(b.validation.result, name)), name
    c = rank(prep, nominal, config("mujoco", trials=4), every=True)
    ra, rc = a.validation.result, c.validation.result
    assert np.mean(ra.code == rc.code) >= 0.9
    # Where both lifted the part, how far the wires closed in before carrying it follows each
    # world's tip gaps alike, while it differs between trials by far more; so does its drop
    # after the pick-up, as it settles onto the last tip. Within 0.03 and 0.05 mm: the pick-up
    # is an impact at the lift speed (the hooks move), whose peak the two backends' collision
    # codes (float32 against float64, their own contact points) resolve a few micrometres apart.
    both = (ra.code == SUCCESS) & (rc.code == SUCCESS)
    assert both.sum() >= 4
    assert np.allclose(ra.pickup_height_m[both], rc.pickup_height_m[both], atol=3e-5)
    assert np.ptp(rc.pickup_height_m[both]) > 1e-4
    assert np.allclose(ra.max_slip_m[both], rc.max_slip_m[both], atol=5e-5)


def test_a_small_pool_streams_trials_with_the_bits_of_one_world_per_trial():
    """Trials through a pool of 2 worlds: each world takes its trial's friction, masses, centre
    of mass and tip heights as it starts it, so 8 trials of two grasps give every bit of the
    pool of 8 worlds, one per trial."""
    pytest.importorskip("mujoco_warp")
    from wiregrasp_batch.physics.scene import buffer_sizes
    from wiregrasp_batch.physics.types import Lift
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    poses = grasps([(0.0215, 0.0, False), (0.0215, 0.0, True)])  # one lifts, one cannot
    cfg = config("cpu", trials=4)
    nominal, _ = nominal_and_prepared(poses, cfg)
    d = trials.draw_trials(cfg.trials, 4, np.full(3, 0.04))
    var = trials.trial_variation(d, 2, 0.5e-3)
    xy, yaw = (np.repeat(a, 4, axis=0) for a in (poses.xy_m, poses.yaw_rad))
    mjm, info = nominal.mjm, nominal.info
    setup = Lift.of(cfg, mjm, info)
    out = {}
    for nworld in (8, 2):
        b = WarpBatch(setup, xy, yaw, "cpu", buffer_sizes(info, cfg.sim), nworld=nworld,
                      variation=var)
        out[nworld] = b.run(cfg.sim.nstep)
    assert len(set(out[8].code.tolist())) >= 2  # the trials differ
    for name in ("code", "t_fail_s", "max_tilt_rad", "max_slip_m", "rise_m", "t_pickup_s",
                 "pickup_height_m", "pen_wire_m"):
        assert np.array_equal(getattr(out[2], name), getattr(out[8], name)), name


# --- commands ------------------------------------------------------------------------------

def write_grasps_json(path, poses):
    doc = [[{"x_m": float(poses.xy_m[k, h, 0]), "y_m": float(poses.xy_m[k, h, 1]),
             "dir": [math.cos(poses.yaw_rad[k, h]), math.sin(poses.yaw_rad[k, h])]}
            for h in range(4)] for k in range(len(poses.xy_m))]
    path.write_text(json.dumps(doc))
    return str(path)


FAST = ["--backend", "mujoco", "--lift-s", "0.3", "--settle-s", "0.05", "--lift-ramp-s", "0.02"]


def test_validate_ranks_every_given_grasp_failing_ones_included(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    gj = write_grasps_json(tmp_path / "g.json", grasps(
        [(0.0215, 0.0, True), (0.0245, 0.0, False), (0.0215, 0.0, False)]))
    out = tmp_path / "o"
    assert main(["validate", stl, "--grasps", gj, "--out", str(out), "--trials", "4",
                 "--fixed-trials", "--ranking-size", "2", *FAST]) == 4  # 4 trials: not robust
    printed = capsys.readouterr().out
    doc = json.loads((out / "results.json").read_text())
    combos = doc["combinations"]
    assert [c["trials"] for c in combos] == [4, 4, 4]
    assert sorted(c["rank"] for c in combos) == [1, 2, 3] and combos[0]["rank"] == 3
    assert combos[0]["successes"] == 0 and combos[2]["successes"] == 4
    for c in combos:
        assert c["p_lower"] <= c["success_probability"] <= c["p_upper"]
    # the 2 best (--ranking-size): the two that lift the box, 4 of 4 each, in margin order
    ranked = [e["grasp"] for e in doc["ranking"]]
    assert sorted(ranked) == [1, 2] and doc["ranking"][0]["margin"] >= doc["ranking"][1]["margin"]
    best = ranked[0]
    assert doc["best"]["grasp"] == best and doc["summary"]["ranking"]["n_ranked"] == 3
    assert "robust successes (lower bound >= 0.9)  0 of 3 ranked" in printed
    assert (f"no grasp reached robust within the budget; best p_lower = 0.51 (grasp {best}, 4/4 "
            "trials; --fixed-trials: 4 trials give at most 0.51, --trials 35 can reach 0.9)"
            in printed)
    header = (out / "combinations.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "grasp"
    assert header[-8:] == ["trials", "successes", "success_probability", "p_lower", "p_upper",
                           "rank", "worst_trial_tilt_deg", "worst_trial_slip_mm"]


def test_run_with_trials_off_and_export_of_the_best(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    out = tmp_path / "o"
    assert main(["run", stl, "--out", str(out), "--max-combinations", "2", "--trials", "0",
                 "--export-grasp", "best", *FAST]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["ranking"] is None and doc["summary"]["ranking"] is None
    assert all(c["trials"] is None and c["p_lower"] is None for c in doc["combinations"])
    assert (out / "grasp_best_bed.glb").stat().st_size > 1000
    assert "robust" not in capsys.readouterr().out
    out2 = tmp_path / "o2"
    # 2 trials cannot make a grasp robust: exit status 4
    assert main(["run", stl, "--out", str(out2), "--max-combinations", "3", "--trials", "2",
                 "--fixed-trials", "--rank-top", "2", "--export-grasp", "best", *FAST]) == 4
    doc = json.loads((out2 / "results.json").read_text())
    ranked = [c for c in doc["combinations"] if c["rank"] is not None]
    assert len(ranked) == 2 and len(doc["ranking"]) == 2
    assert doc["best"]["grasp"] == doc["ranking"][0]["grasp"]
    assert "robust successes" in capsys.readouterr().out


def test_plan_cannot_export_the_best_grasp(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    code = main(["plan", stl, "--out", str(tmp_path / "o"), "--export-grasp", "best"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "box.stl" in err[0] and "run PART" in err[0]


def test_sweep_stores_the_probabilities_and_the_report_shows_the_best(tmp_path, capsys):
    from wiregrasp_batch.sweep.store import APPLICATION_ID, Store

    folder = tmp_path / "in"
    folder.mkdir()
    shapes.write_binary_stl(folder / "box.stl", shapes.square(40.0, 10.0))
    out = tmp_path / "out"
    assert main(["sweep", str(folder), "--out", str(out), "--max-combinations", "3",
                 "--trials", "2", "--fixed-trials", "--workers", "1", "--quiet", *FAST]) == 0
    with sqlite3.connect(out / "results.sqlite") as c:
        got = c.execute("SELECT grasp, trials, successes, p_lower, p_upper, rank FROM "
                        "combinations ORDER BY rank").fetchall()
    assert len(got) == 3 and all(r[1] == 2 and r[3] <= r[4] for r in got)
    assert [r[5] for r in got] == [1, 2, 3]
    assert main(["report", str(out)]) == 0
    page = (out / "report" / "index.html").read_text()
    assert f"#{got[0][0]}: {got[0][2]}/2, p " in page
    capsys.readouterr()
    # A store made before the trial columns existed gets them.
    old = tmp_path / "old.sqlite"
    with sqlite3.connect(old) as c:
        hooks = ", ".join(f"hook{h}_{k} REAL" for h in range(4) for k in ("x_m", "y_m", "yaw_rad"))
        c.execute("CREATE TABLE combinations (part_sha256 TEXT NOT NULL, params_hash TEXT NOT "
                  "NULL, idx INTEGER NOT NULL, indices TEXT, verdict TEXT NOT NULL, t_fail_s "
                  "REAL, max_tilt_deg REAL, max_slip_mm REAL, max_penetration_mm REAL, trusted "
                  f"INTEGER, {hooks}, PRIMARY KEY (part_sha256, params_hash, idx))")
        c.execute(f"PRAGMA application_id={APPLICATION_ID}")  # a store: its id says so
    Store(str(old)).close()
    with sqlite3.connect(old) as c:
        cols = [r[1] for r in c.execute("PRAGMA table_info(combinations)")]
    assert cols[-9:] == ["trials", "successes", "success_probability", "p_lower", "p_upper",
                         "rank", "worst_trial_tilt_deg", "worst_trial_slip_mm", "grasp"]


def test_bench_ranking_row(tmp_path, capsys):
    """The ranking row: the same trials on the Warp backend (Warp's CPU device here) and on
    MuJoCo C, with their ratio (times are never asserted)."""
    pytest.importorskip("mujoco_warp")
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    out = tmp_path / "bench"
    assert main(["bench", "--parts", stl, "--sizes", "2", "--nstep", "11", "--mujoco-nstep", "5",
                 "--lift-s", "0.3", "--e2e-combinations", "0", "--backend", "cpu",
                 "--rank-top", "2", "--trials", "2", "--rank-combinations", "3",
                 "--rule-combinations", "0", "--out", str(out)]) == 0
    r = json.loads((out / "bench.json").read_text())["ranking"]
    assert r["n_nominal"] == 3 and r["n_ranked"] == 2 and r["n_trials"] == 4
    assert r["warp_backend"] == "cpu" and r["mujoco_backend"] == "mujoco"
    assert r["ratio"] == pytest.approx(r["mujoco_s"] / r["warp_s"])
    assert 0.0 <= r["trial_verdicts_equal"] <= 1.0
    assert "Ranking, box.stl" in (out / "bench.md").read_text()
    capsys.readouterr()


def test_the_pinwheel_grasp_holds_as_often_as_the_midpoint_grasp():
    """Four hooks 10 mm off their sides' midpoints (turning the same way round) carry the box
    through a cell's errors as surely as hooks at the midpoints: every one of 8 trials succeeds
    for both, neither turning about the vertical. (How hooks without a velocity dragged a
    pinwheel trial's tilted part into a wire: tests/test_hooks.py.)"""
    poses = grasps([(0.0215, 0.0, False), (0.0215, 0.01, False)])
    cfg = config(trials=8)
    nominal, prep = nominal_and_prepared(poses, cfg)
    assert nominal.result.code.tolist() == [SUCCESS, SUCCESS]
    rk = rank(prep, nominal, cfg, every=True)
    assert rk.scores.successes.tolist() == [8, 8] and rk.scores.trials.tolist() == [8, 8]
    assert np.degrees(rk.validation.result.max_yaw_rad).max() < 0.5  # not turned about z


@pytest.mark.parametrize("backend", ["mujoco", "cpu"])
def test_a_trial_lighter_or_heavier_than_the_part_is_picked_up_at_its_own_weight(backend):
    """The pick-up compares the tips' load with the world's own weight: a trial at half or 1.5
    times the density is carried level like the nominal part, picked up at the same step
    (measured against the nominal weight, the light one never hands the tips 90 % of it while
    the hooks speed up at the default rate, and is 'never picked up')."""
    from wiregrasp_batch.physics.variations import WorldVariation

    if backend == "cpu":
        pytest.importorskip("mujoco_warp")
    poses = grasps([(0.0215, 0.0, False)] * 3)
    var = WorldVariation(np.full(3, 0.8), np.array([0.5, 1.0, 1.5]), np.zeros((3, 3)),
                         np.zeros((3, 4)))
    cfg = Config(sim=SimParams(backend=backend, **{**SHORT, "lift_ramp_s": 0.1}))
    part = box_part()
    pieces = [(part.vertices, part.faces.astype(np.int32))]
    res = validate_grasps(part, poses, cfg, pieces=pieces, variation=var).result
    assert np.all(res.code == SUCCESS)
    assert np.all(res.t_pickup_s > 0) and np.ptp(res.t_pickup_s) < 2e-3
    assert np.all(res.max_slip_m < 1e-3)
