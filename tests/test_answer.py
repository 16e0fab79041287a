"""The answer a cell can use, on the 40 x 40 x 10 mm box: one grasp number everywhere, the
hooks in the STL's frame and a file to send that ``validate`` reads back to the same verdict,
a race of trials that reaches robust, no best grasp without a success, the versions and the
layout of the output files (checked against docs/schema)."""

import contextlib
import csv
import dataclasses
import io
import json
import math
import os

import numpy as np
import pytest
import shapes
from helpers import SHORT_ARGS, assert_error_line, known_grasps, write_box

pytest.importorskip("mujoco")

from wiregrasp_batch.cli import main  # noqa: E402
from wiregrasp_batch.commands import NO_GRASP_EXIT, NOT_ROBUST_EXIT  # noqa: E402
from wiregrasp_batch.params import Config, SimParams, TrialParams  # noqa: E402
from wiregrasp_batch.physics import race, ranking  # noqa: E402
from wiregrasp_batch.physics.validate import validate_grasps  # noqa: E402
from wiregrasp_batch.pipeline import Prepared, rank  # noqa: E402
from wiregrasp_batch.planning.hooks import HookPoses  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
FAST = ["--backend", "mujoco", *SHORT_ARGS]


def call(*args):
    """``cli.main(args)`` in this process (any fixture scope). Returns (code, stdout,
    stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as e:  # argparse: --version, usage errors
            code = e.code
    return code, out.getvalue(), err.getvalue()


def load(path):
    with open(path) as f:
        return json.load(f)


@pytest.fixture(scope="module")
def box_run(tmp_path_factory):
    """``run`` on the box: 3 of its quadruples, the default race, a decomposition cache of its
    own (so that the decomposition is computed here). Returns (stl, out, stdout, cache)."""
    tmp = tmp_path_factory.mktemp("answer")
    stl, out, cache = write_box(tmp), tmp / "o", tmp / "cache"
    code, printed, err = call("run", stl, "--out", out, "--max-combinations", 3,
                              "--cache-dir", cache, *FAST)
    assert code == 0, err
    return stl, out, printed, cache


# --- one grasp number ---------------------------------------------------------------------

def test_one_grasp_number_everywhere(box_run):
    """The summary, results.json (best, ranking, each combination), combinations.csv and the
    plan agree on the grasp's number: its quadruple index in plan.json."""
    _, out, printed, _ = box_run
    doc, plan = load(out / "results.json"), load(out / "plan.json")
    n = doc["best"]["grasp"]
    assert f"send grasp {n} (robust" in printed
    assert f"ranking: grasp {n}: robust" in printed and f"1. grasp {n}:" in printed
    assert doc["ranking"][0]["grasp"] == n == doc["summary"]["ranking"]["leader"]["grasp"]
    with open(out / "combinations.csv") as f:
        first = next(r for r in csv.DictReader(f) if r["rank"] == "1")
    assert int(first["grasp"]) == n
    combo = next(c for c in doc["combinations"] if c["grasp"] == n)
    assert combo["indices"] == plan["quadruples"][n] == doc["best"]["indices"]
    # the numbers are the plan's: each combination's hooks sit on its quadruple's candidates
    cands = plan["candidates"]
    for c in doc["combinations"]:
        for h, i in zip(c["hooks"], plan["quadruples"][c["grasp"]], strict=True):
            assert (h["x_m"], h["y_m"]) == (cands[i]["x_m"], cands[i]["y_m"])
            assert h["yaw_rad"] == pytest.approx(math.atan2(cands[i]["dir"][1],
                                                            cands[i]["dir"][0]))


def test_export_and_validate_round_trip(box_run, tmp_path):
    """run -> its grasp number -> --export-grasp N (the same hooks as best_grasp.json) ->
    validate best_grasp.json: the same nominal verdict and hooks, and the grasp keeps its
    number."""
    stl, out, _, cache = box_run
    doc = load(out / "results.json")
    n = doc["best"]["grasp"]
    code, printed, _ = call("plan", stl, "--out", tmp_path / "p", "--export-grasp", n)
    assert code == 0
    exported, best = load(tmp_path / "p" / f"grasp_{n}.json"), load(out / "best_grasp.json")
    assert len(exported["grasps"]) == len(best["grasps"]) == 1
    for a, b in zip(exported["grasps"][0]["hooks"], best["grasps"][0]["hooks"], strict=True):
        assert (a["x_m"], a["y_m"], a["dir"], a["grasp"]) == (b["x_m"], b["y_m"], b["dir"], n)
        assert a["stl"] == b["stl"]
    assert exported["grasps"][0]["robust"] is None  # plan runs no trials
    code, printed, err = call("validate", stl, "--grasps", out / "best_grasp.json", "--out",
                              tmp_path / "v", "--trials", 0, "--cache-dir", cache, *FAST)
    assert code == 0, err
    again = load(tmp_path / "v" / "results.json")
    (combo,) = again["combinations"]
    nominal = next(c for c in doc["combinations"] if c["grasp"] == n)
    assert combo["verdict"] == nominal["verdict"] == "success"
    assert combo["grasp"] == n  # the grasp file's number
    for h, g in zip(combo["hooks"], nominal["hooks"], strict=True):
        assert (h["x_m"], h["y_m"]) == (g["x_m"], g["y_m"])
        turn = (h["yaw_rad"] - g["yaw_rad"] + math.pi) % (2 * math.pi) - math.pi
        assert abs(turn) < 1e-12
    assert again["best"]["grasp"] == n and f"send grasp {n} (not ranked" in printed


def test_the_grasp_file_carries_what_a_cell_needs(box_run):
    """best_grasp.json on its own: the grasp's trials and robustness, the part's file, sha256
    and units, its placement and the tool's version."""
    stl, out, _, _ = box_run
    doc, best = load(out / "results.json"), load(out / "best_grasp.json")
    (g,) = best["grasps"]
    assert (g["grasp"], g["robust"], g["p_lower"], g["successes"], g["trials"]) == (
        doc["best"]["grasp"], True, doc["best"]["p_lower"], 35, 35)
    assert best["part"]["sha256"] == doc["sha256"] and best["part"]["units"] == "mm"
    assert best["part"]["file"] == os.path.abspath(stl)
    assert best["placement"] == doc["best"]["placement"]
    assert best["placement"]["orientation"] == "as-is"
    assert best["versions"]["wiregrasp_batch"] == doc["versions"]["wiregrasp_batch"]


def test_hooks_in_the_stl_frame_as_printed(box_run):
    """As printed, the STL's frame is the part frame in file units: mm for the box; the bends
    sit 0.9 mm (tip gap 0.5 + wire radius 0.4) under its bottom face, which lies on the bed
    (z = 0 there)."""
    _, out, printed, _ = box_run
    best = load(out / "results.json")["best"]
    assert best["placement"]["orientation"] == "as-is"
    assert best["placement"]["stl_down"] == [0.0, 0.0, -1.0]
    assert best["placement"]["pose_on_bed"]["position_m"] == [0.0, 0.0, 0.0]
    for h in best["hooks"]:
        s = h["stl"]
        assert s["units"] == "mm"
        assert (s["x"], s["y"]) == pytest.approx((1e3 * h["x_m"], 1e3 * h["y_m"]), abs=1e-8)
        assert s["z"] == pytest.approx(-0.9) and h["z_m"] == pytest.approx(-0.9e-3)
        assert s["dir"] == pytest.approx([h["dir"][0], h["dir"][1], 0.0], abs=1e-12)
        # on the offset outline (1.5 mm out from the 40 mm sides), the tip pointing inward
        assert max(abs(s["x"]), abs(s["y"])) == pytest.approx(21.5, abs=0.05)
        assert np.dot(s["dir"][:2], [s["x"], s["y"]]) < 0
        assert (f"{h['hook']:<5}{s['x']:>10.2f}{s['y']:>10.2f}{s['z']:>10.2f}" in printed)
        assert f"|{1e3 * h['x_m']:>10.2f}{1e3 * h['y_m']:>10.2f}     -0.90  (" in printed


def test_flat_placement_maps_back_to_the_stl(tmp_path, capsys):
    """A 40 x 10 x 30 mm box laid flat rests on a 40 x 30 face: the STL's y points down, and
    every hook's bend lies 0.9 mm beyond that face (y = -5.9 or 5.9 mm in the file); mapped
    forward by plan.json's orientation_transform, the STL coordinates give the part-frame
    hooks. The same box written in metres gives the same hooks in metres."""
    rows = {}
    for unit, scale in (("mm", 1.0), ("m", 1e-3)):
        stl = shapes.write_binary_stl(tmp_path / f"b_{unit}.stl",
                                      shapes.box(size=(40.0, 10.0, 30.0)) * scale)
        out = tmp_path / unit
        code = main(["plan", stl, "--out", str(out), "--units", unit, "--orientation", "flat",
                     "--export-grasp", "0"])
        capsys.readouterr()
        assert code == 0
        hooks = load(out / "grasp_0.json")["grasps"][0]["hooks"]
        t = np.array(load(out / "plan.json")["orientation_transform"])
        rows[unit] = hooks
        for h in hooks:
            s = h["stl"]
            assert s["units"] == unit
            part = t[:3, :3] @ (np.array([s["x"], s["y"], s["z"]]) * 1e-3 / scale)
            assert part[:2] == pytest.approx([h["x_m"], h["y_m"]], abs=1e-12)
            assert t[:3, :3] @ s["dir"] == pytest.approx([*h["dir"], 0.0], abs=1e-9)
            assert abs(s["y"]) == pytest.approx(5.9 * scale, abs=1e-6 * scale)
        assert len({round(h["stl"]["y"], 9) for h in hooks}) == 1
    for a, b in zip(rows["mm"], rows["m"], strict=True):
        assert a["x_m"] == pytest.approx(b["x_m"], abs=1e-9)
        assert a["stl"]["x"] * 1e-3 == pytest.approx(b["stl"]["x"], abs=1e-9)


def test_one_frame_story_on_a_part_laid_flat(tmp_path, capsys):
    """The 40 x 10 x 30 mm box (its corner at the STL's origin, so that the STL's origin is
    not under the part) laid flat: the pose on the bed maps the STL's vertices onto the bed
    (lowest point at z = 0, the 10 mm side up), its quaternion is its matrix's rotation, and
    it maps each hook's STL-frame bend and tip direction onto its bed-frame ones (x_m, y_m,
    z_m = -0.9 mm, dir); the printed table gives both in mm to 0.01 mm, and the exported
    meshes are named for the bed frame, in which they lie."""
    import trimesh

    tris = shapes.box((20.0, 5.0), (40.0, 10.0, 30.0))
    stl = shapes.write_binary_stl(tmp_path / "b.stl", tris)
    out = tmp_path / "o"
    code, printed, err = call("plan", stl, "--out", out, "--units", "mm", "--orientation",
                              "flat", "--export-grasp", "0")
    assert code == 0, err
    doc = load(out / "grasp_0.json")
    place = doc["placement"]
    pose = np.array(place["pose_on_bed"]["matrix"])
    assert pose[:3, 3] == pytest.approx(place["pose_on_bed"]["position_m"])
    q = np.array(place["pose_on_bed"]["quat_wxyz"])
    assert np.linalg.norm(q) == pytest.approx(1.0) and q[0] >= 0
    assert trimesh.transformations.quaternion_matrix(q)[:3, :3] == pytest.approx(pose[:3, :3])
    on_bed = trimesh.transform_points(tris.reshape(-1, 3) * 1e-3, pose)
    assert on_bed[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    assert on_bed[:, 2].max() == pytest.approx(0.010, abs=1e-9)
    assert sorted(place["size_mm"]) == pytest.approx([10.0, 30.0, 40.0])
    for h in doc["grasps"][0]["hooks"]:
        s = h["stl"]
        bend = trimesh.transform_points([np.array([s["x"], s["y"], s["z"]]) * 1e-3], pose)[0]
        assert bend == pytest.approx([h["x_m"], h["y_m"], h["z_m"]], abs=1e-12)
        assert h["z_m"] == pytest.approx(-0.9e-3)
        assert pose[:3, :3] @ s["dir"] == pytest.approx([*h["dir"], 0.0], abs=1e-9)
    assert doc["frame"].startswith("bed frame")
    lines = printed.splitlines()
    assert not any("send grasp" in ln for ln in lines)  # plan chooses no grasp
    assert (out / "grasp_0_bed.glb").is_file() and (out / "grasp_0_bed.stl").is_file()
    mesh = trimesh.load(out / "grasp_0_bed.stl")
    assert mesh.bounds[0, 2] == pytest.approx(-0.9e-3 - 0.4e-3, abs=1e-5)  # the tips, buried
    from wiregrasp_batch.reporting.exports import hooks_table

    table = hooks_table(doc["grasps"][0]["hooks"], place)
    assert table[0].startswith("placement: laid flat (--orientation flat)")
    assert "the STL's origin at (" in table[1] and "(w, x, y, z)" in table[1]
    h0 = doc["grasps"][0]["hooks"][0]
    assert f"{h0['stl']['x']:>10.2f}" in table[3] and f"{1e3 * h0['x_m']:>10.2f}" in table[3]
    assert "     -0.90  (" in table[3]


def test_validate_takes_the_placement_from_the_grasp_file(tmp_path):
    """A grasp file made laid flat: validate without --orientation lays the part flat as the
    file says and keeps the grasp's number; with --orientation as-is it refuses in one line
    (exit 2) before any work, as it does for another --units."""
    stl = shapes.write_binary_stl(tmp_path / "b.stl", shapes.box(size=(40.0, 10.0, 30.0)))
    assert call("plan", stl, "--out", tmp_path / "p", "--orientation", "flat",
                "--export-grasp", 7)[0] == 0
    grasps = tmp_path / "p" / "grasp_7.json"
    code, printed, err = call("validate", stl, "--grasps", grasps, "--out", tmp_path / "v",
                              "--trials", 0, *FAST)
    assert code == 0, err
    doc = load(tmp_path / "v" / "results.json")
    assert doc["params"]["plan"]["orientation"] == "flat"
    assert doc["combinations"][0]["verdict"] == "success"
    assert doc["combinations"][0]["grasp"] == 7 == doc["best"]["grasp"]
    assert "lies inside the part's outline" not in err
    for option, value, was in (("--orientation", "as-is", "flat"), ("--units", "in", "mm")):
        code, _, err = call("validate", stl, "--grasps", grasps, "--out", tmp_path / "w",
                            option, value, *FAST)
        said = assert_error_line(code, err, grasps)
        assert said.startswith(f"its grasps were made with {option} {was}, not {option} "
                               f"{value}")
        assert not (tmp_path / "w").exists()
    # the same option as the file's is no mismatch
    assert call("validate", stl, "--grasps", grasps, "--out", tmp_path / "x", "--orientation",
                "flat", "--trials", 0, *FAST)[0] == 0


def test_the_grasp_file_says_its_bed_and_validate_takes_it(tmp_path):
    """A grasp validated from a plate says so in its file; validate without --bed lifts it from
    a plate, and --bed powder from the powder (the bed is the cell's choice, not the grasp's).
    A grasp only planned names no bed."""
    stl = shapes.write_binary_stl(tmp_path / "b.stl", shapes.box(size=(40.0, 10.0, 30.0)))
    assert call("plan", stl, "--out", tmp_path / "p", "--orientation", "flat",
                "--export-grasp", 7)[0] == 0
    assert load(tmp_path / "p" / "grasp_7.json")["bed"] is None
    assert call("validate", stl, "--grasps", tmp_path / "p" / "grasp_7.json", "--out",
                tmp_path / "r", "--bed", "plate", "--trials", 0, *FAST)[0] == 0
    grasps = tmp_path / "r" / "best_grasp.json"
    assert load(grasps)["bed"] == "plate"
    for given, bed in ((), "plate"), (("--bed", "powder"), "powder"):
        out = tmp_path / f"v_{bed}"
        code, _, err = call("validate", stl, "--grasps", grasps, "--out", out, "--trials", 0,
                            *given, *FAST)
        assert code == 0, err
        doc = load(out / "results.json")
        assert doc["summary"]["bed"] == doc["params"]["scene"]["bed"] == bed
        assert load(out / "best_grasp.json")["bed"] == bed


def test_a_grasp_that_is_not_robust_exits_4_and_says_what_to_do(tmp_path):
    """The box's grasps succeed in every trial, but 4 trials bound the probability at 0.51
    only (--max-trials 4): exit status 4, best_grasp.json says not robust, and the last line
    says what to try; the same part raced to robust exits 0 (box_run)."""
    stl = write_box(tmp_path)
    out = tmp_path / "o"
    code, printed, err = call("run", stl, "--out", out, "--max-combinations", 2, "--trials", 4,
                              "--max-trials", 4, *FAST)
    assert code == NOT_ROBUST_EXIT == 4, err
    assert NOT_ROBUST_EXIT not in (0, 1, 2, NO_GRASP_EXIT)
    (g,) = load(out / "best_grasp.json")["grasps"]
    assert g["robust"] is False and g["p_lower"] == pytest.approx(0.51, abs=0.01)
    assert (g["successes"], g["trials"]) == (4, 4)
    last = printed.splitlines()[-1]
    assert last.startswith(f"not robust: grasp {g['grasp']} succeeded in 4 of 4 trials")
    assert "--max-trials 8" in last and "--orientation flat" in last
    assert f"grasp found, NOT robust: grasp {g['grasp']}" in printed


# --- the race -----------------------------------------------------------------------------

def test_the_race_reaches_robust_on_the_box(box_run):
    """Every box grasp succeeds: after a first round of 8 trials the three get 27 more, and
    the leader's lower bound reaches 0.9 at 35 trials; the summary says so, with the order
    key."""
    _, out, printed, _ = box_run
    doc = load(out / "results.json")
    r = doc["summary"]["ranking"]
    assert r["outcome"] == "robust" and r["n_robust"] >= 1
    (a, b) = [(x["grasps"], x["first_trial"], x["trials"]) for x in r["rounds"]]
    assert a == (3, 0, 8) and b[1:] == (8, 27) and 1 <= b[0] <= 3
    assert r["n_trials"] == 3 * 8 + b[0] * 27
    lead = r["leader"]
    assert r["message"] == f"grasp {lead['grasp']}: robust, p >= 0.9 after 35 trials"
    assert r["message"] in printed and f"order: {ranking.ORDER_KEY}" in printed
    best = doc["best"]
    assert best["robust"] and best["p_lower"] >= 0.9 and best["successes"] == 35
    # the worst successful trial beside the nominal lift
    assert best["worst_trial_tilt_deg"] >= best["nominal_tilt_deg"]
    assert "worst trial tilt" in printed


def test_robust_grasps_keep_their_order_whatever_rank_top():
    """Three sure grasps of the box (hooks on the four offset sides, tips 3 mm under it),
    raced with --rank-top 3 and 2: the grasps robust in both come in the same order (the same
    trials, ties broken by the order key)."""
    from helpers import H

    inward = np.array([np.pi, 0.0, -np.pi / 2, np.pi / 2])
    xy = np.stack([np.array([[H, o], [-H, -o], [-o, H], [o, -H]]) for o in (0.0, 4e-3, 8e-3)])
    poses = HookPoses(xy_m=xy, yaw_rad=np.stack([inward] * 3))
    orders = []
    for top in (3, 2):
        cfg = _config(rank_top=top)
        nominal, prep = _box_prepared(poses, cfg)
        assert nominal.result.code.tolist() == [0, 0, 0]
        sc = rank(prep, nominal, cfg).scores
        orders.append([int(sc.ids[r]) for r in sc.order if sc.p_lower[r] >= 0.9])
    both = set(orders[0]) & set(orders[1])
    assert len(both) == 2
    assert [g for g in orders[0] if g in both] == [g for g in orders[1] if g in both]


def _box_prepared(poses, cfg):
    from helpers import box_part

    part = box_part()
    pieces = [(part.vertices, part.faces.astype(np.int32))]
    nominal = validate_grasps(part, poses, cfg, pieces=pieces)
    return nominal, Prepared(path="box.stl", sha256="", part=part, poses=poses, pieces=pieces)


def _config(**trial_kw):
    return Config(sim=SimParams(backend="mujoco", lift_s=0.3, settle_s=0.05),
                  trials=TrialParams(**trial_kw))


@pytest.fixture(scope="module")
def raced():
    """The box's sure grasp and its always-failing one (tips outward), raced."""
    g = known_grasps()
    poses = HookPoses(g.xy_m[[0, 2]], g.yaw_rad[[0, 2]])
    cfg = _config()
    nominal, prep = _box_prepared(poses, cfg)
    assert nominal.result.code.tolist() == [0, 1]  # success, fall
    return nominal, prep, rank(prep, nominal, cfg, every=True)


def test_a_sure_grasp_reaches_robust_and_a_failing_one_drops_out(raced):
    _, _, rk = raced
    s = rk.scores
    assert rk.outcome == race.ROBUST
    assert s.trials.tolist() == [35, 8] and s.successes.tolist() == [35, 0]
    assert [r.rows.tolist() for r in rk.rounds] == [[0, 1], [0]]
    assert s.p_lower[0] >= 0.9 and s.grasp[s.order].tolist() == [0, 1]


def test_a_round_draws_the_same_trials_as_one_long_run(raced):
    """Trial k's errors are the same for every grasp and every round: the race's trials of
    the sure grasp are, bit for bit, those of 35 fixed trials."""
    nominal, prep, rk = raced
    fixed = rank(prep, nominal, _config(trials=35, race=False), every=True)
    (one,) = fixed.rounds
    assert (one.first, one.count) == (0, 35)
    for name in ("code", "max_slip_m", "max_tilt_rad"):
        got = np.concatenate([getattr(r.validation.result, name).reshape(
            len(r.rows), r.count)[list(r.rows).index(0)] for r in rk.rounds])
        assert np.array_equal(got, getattr(one.validation.result, name)[:35]), name


def test_the_budget_ends_the_race_with_its_sentence(raced):
    """A budget of 20 lifts: 2 grasps x 8, then the leader alone with the 4 left; the race
    ends there, and the sentence says no grasp reached robust."""
    nominal, prep, _ = raced
    rk = rank(prep, nominal, _config(trial_budget=20), every=True)
    assert rk.outcome == race.BUDGET
    assert [(r.rows.tolist(), r.first, r.count) for r in rk.rounds] == [([0, 1], 0, 8),
                                                                         ([0], 8, 4)]
    from wiregrasp_batch.reporting.results import ranking_summary

    msg = ranking_summary(rk, _config(trial_budget=20).trials)["message"]
    assert msg.startswith("no grasp reached robust within the budget; best p_lower = 0.76 "
                          "(grasp 0, 12/12 trials; --trial-budget 20 lifts spent)")


def test_the_ranking_reports_every_round_s_backend_and_notes(raced):
    """Each round is its own validation: the ranking's notes are every round's (a contact
    buffer that overflowed in the second round is reported, named by its round), its backend
    each round's."""
    pytest.importorskip("mujoco_warp")
    nominal, prep, _ = raced
    cfg = dataclasses.replace(_config(trial_budget=20), sim=SimParams(
        backend="cpu", lift_s=0.3, settle_s=0.05, nconmax=4, njmax=12))
    rk = rank(prep, nominal, cfg, every=True)
    from wiregrasp_batch.reporting.results import ranking_summary

    s = ranking_summary(rk, cfg.trials)
    assert len(rk.rounds) == 2 and s["backend"] == "cpu"
    for k in (1, 2):
        assert any(n.startswith(f"round {k}: ") and "overflow" in n for n in s["notes"]), k
    assert len(s["notes"]) == sum(len(r.validation.notes) for r in rk.rounds)


def _scores(successes, trials, ids=None):
    """GraspScores of grasps with these successes of these trials (no tilt, no slip)."""
    k = max(trials)
    code = np.ones((len(trials), k), np.int32)
    ran = np.zeros((len(trials), k), bool)
    for g, (s, n) in enumerate(zip(successes, trials, strict=True)):
        code[g, :s] = 0
        ran[g, :n] = True
    z = np.zeros(code.shape)
    return ranking.score_trials(np.arange(len(trials)), code, z, z, 5e-3, 0.17, ran, ids)


def test_race_rounds_and_stops():
    tp = TrialParams()
    assert race.trials_to_reach(8, 8, 0.9, 256) == 35 == ranking.trials_for_robust()
    assert race.trials_to_reach(7, 8, 0.9, 256) > 35
    assert race.trials_to_reach(7, 8, 0.9, 40) is None
    s = _scores([8, 8, 1], [8, 8, 8])
    rnd, why, surv = race.next_round(s, [0, 1, 2], 8, 24, tp)
    assert why is None and surv.tolist() == [0, 1]  # 1 of 8: upper bound 0.47 < 0.68
    assert (rnd.rows.tolist(), rnd.first, rnd.count) == ([0, 1], 8, 27)
    # the budget gives the round to the best it can, at least to the leader
    tight = TrialParams(trial_budget=24 + 30)
    assert race.next_round(s, [0, 1, 2], 8, 24, tight)[0].rows.tolist() == [0]
    last = race.next_round(s, [0, 1, 2], 8, 24, TrialParams(trial_budget=34))[0]
    assert (last.rows.tolist(), last.count) == ([0], 10)
    assert race.next_round(s, [0, 1, 2], 8, 24, TrialParams(trial_budget=24))[1] == race.BUDGET
    assert race.next_round(s, [0, 1, 2], 8, 24, TrialParams(max_trials=8))[1] == race.MAX_TRIALS
    assert race.next_round(s, [0, 1, 2], 8, 24, TrialParams(race=False))[1] == race.FIXED
    assert race.next_round(_scores([35], [35]), [0], 35, 35, tp)[1] == race.ROBUST
    # 4 of 8 at best: no upper bound reaches 0.9
    assert race.next_round(_scores([4, 3], [8, 8]), [0, 1], 8, 16, tp)[1] == race.UNREACHABLE


def test_ties_are_broken_by_the_grasp_number():
    s = _scores([8, 8, 8], [8, 8, 8], ids=[40, 7, 12])
    assert s.ids[s.order].tolist() == [7, 12, 40]


# --- no success, no best grasp ------------------------------------------------------------

@pytest.fixture(scope="module")
def failing_run(tmp_path_factory):
    """``run`` on the box with tips too short to reach under it (0.2 mm): every grasp falls.
    An earlier run's answer files lie in the folder."""
    tmp = tmp_path_factory.mktemp("failing")
    stl, out = write_box(tmp), tmp / "o"
    out.mkdir()
    for stale in ("best_grasp.png", "best_grasp.json"):
        (out / stale).write_text("from an earlier run")
    code, printed, err = call("run", stl, "--out", out, "--max-combinations", 2,
                              "--tip-length-mm", 0.2, "--export-grasp", "best", *FAST)
    return code, out, printed, err


def test_no_success_has_no_best_grasp(failing_run):
    code, out, printed, err = failing_run
    assert code == NO_GRASP_EXIT == 3 and err == ""
    doc = load(out / "results.json")
    assert doc["best"] is None
    nb = doc["no_best"]
    assert nb["counts"]["fall"] == 2 and sum(nb["counts"].values()) == 2
    assert nb["reason"] == ("none of the 2 grasps validated succeeded in the nominal lift "
                            "(fall 2, tilt 0, unstable 0)")
    assert f"no grasp to send: {nb['reason']}" in printed
    assert "note: no grasp to export as grasp_best" in printed
    assert (out / "failures.png").stat().st_size > 1000
    for gone in ("best_grasp.png", "best_grasp.json", "grasp_best_bed.glb"):
        assert not (out / gone).exists(), gone
    assert "send grasp" not in printed and "best_grasp" not in printed.split("wrote")[-1]


# --- versions, timings, layout ------------------------------------------------------------

def test_version_names_the_physics_packages():
    from importlib import metadata

    import wiregrasp_batch

    code, printed, _ = call("--version")
    assert code == 0
    assert printed.startswith(f"wiregrasp_batch {wiregrasp_batch.__version__} (mujoco "
                              f"{metadata.version('mujoco')}, mujoco_warp "
                              f"{metadata.version('mujoco-warp')}, warp "
                              f"{metadata.version('warp-lang')}")


def test_results_carry_versions_rates_and_the_decomposition(box_run, tmp_path):
    stl, out, _, cache = box_run
    doc = load(out / "results.json")
    assert doc["schema_version"] == load(out / "plan.json")["schema_version"] == 2
    assert doc["versions"]["wiregrasp_batch"] and doc["versions"]["mujoco"]
    s = doc["summary"]
    # grasps/s over the lifts' simulation, the wall time apart
    assert s["grasps_per_s"] == pytest.approx(3 / s["simulate_seconds"], rel=1e-3)
    assert s["simulate_seconds"] < s["wall_seconds"]
    # the box was decomposed in this run (its own cache): CoACD's real time
    d = s["decomposition"]
    assert d["cached"] is False and d["coacd_seconds"] > 0
    assert d["seconds"] >= d["coacd_seconds"] and s["timings_s"]["decompose"] == d["seconds"]
    code, _, _ = call("run", stl, "--out", tmp_path / "o", "--max-combinations", 1,
                      "--trials", 0, "--cache-dir", cache, *FAST)
    again = load(tmp_path / "o" / "results.json")["summary"]["decomposition"]
    assert code == 0 and again["cached"] is True
    assert again["coacd_seconds"] == d["coacd_seconds"] and again["seconds"] < d["seconds"]


def test_output_files_follow_their_schemas(box_run, failing_run):
    jsonschema = pytest.importorskip("jsonschema")
    schema = {n: load(os.path.join(ROOT, "docs", "schema", f"{n}.schema.json"))
              for n in ("results", "plan", "grasps")}
    for s in schema.values():
        jsonschema.Draft202012Validator.check_schema(s)
    for out in (box_run[1], failing_run[1]):
        jsonschema.validate(load(out / "results.json"), schema["results"])
        jsonschema.validate(load(out / "plan.json"), schema["plan"])
    jsonschema.validate(load(box_run[1] / "best_grasp.json"), schema["grasps"])
    jsonschema.validate([[{"x_m": 0.0, "y_m": 0.0, "dir": [1.0, 0.0]}] * 4], schema["grasps"])
    # the schema holds the answer to what it says: a results.json without its best is refused
    broken = load(box_run[1] / "results.json")
    del broken["best"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema["results"])


def test_a_store_without_the_answer_columns_gets_them(tmp_path):
    """A sweep store made before the grasp numbers and the answer existed: opening it adds
    parts.best_grasp, best_p_lower, robust and combinations.worst_trial_*, grasp; the report
    reads it as it is before (read-only) and after, falling back on the row index where a
    combination has no number."""
    import sqlite3

    from wiregrasp_batch.sweep.report import best_grasps
    from wiregrasp_batch.sweep.store import APPLICATION_ID, SCHEMA, Store

    new = ("  best_grasp INTEGER,\n  best_p_lower REAL,\n  robust INTEGER,\n  units TEXT,\n"
           "  orientation TEXT,\n  size_x_mm REAL,\n  size_y_mm REAL,\n  size_z_mm REAL,\n"
           "  bed TEXT,\n",
           "  worst_trial_tilt_deg REAL,\n  worst_trial_slip_mm REAL,\n  grasp INTEGER,\n")
    old = SCHEMA
    for cols in new:
        assert cols in old
        old = old.replace(cols, "")
    db = tmp_path / "results.sqlite"
    with sqlite3.connect(db) as c:
        c.executescript(old)
        c.execute(f"PRAGMA application_id={APPLICATION_ID}")
        c.execute("INSERT INTO parts (sha256, params_hash, path, status) "
                  "VALUES ('a', 'p', 'a.stl', 'done')")
        c.execute("INSERT INTO combinations (part_sha256, params_hash, idx, verdict, rank) "
                  "VALUES ('a', 'p', 5, 'success', 1)")
    # the report reads the older layout as it is (read-only: nothing added, nothing written)
    before = db.read_bytes()
    assert call("report", tmp_path)[0] == 0
    assert db.read_bytes() == before
    assert ">#5: " in (tmp_path / "report" / "index.html").read_text()  # its row index
    Store(str(db)).close()
    with sqlite3.connect(db) as c:
        parts = [r[1] for r in c.execute("PRAGMA table_info(parts)")]
        combos = [r[1] for r in c.execute("PRAGMA table_info(combinations)")]
        assert parts[-9:] == ["best_grasp", "best_p_lower", "robust", "units", "orientation",
                              "size_x_mm", "size_y_mm", "size_z_mm", "bed"]
        assert combos[-3:] == ["worst_trial_tilt_deg", "worst_trial_slip_mm", "grasp"]
        assert best_grasps(c, "a", "p")[0]["grasp"] == 5
