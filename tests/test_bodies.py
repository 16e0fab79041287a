"""Files of several bodies: each body is a part of its own (``--bodies split``), or the whole file
is one (``merged``, the behaviour for a file of one body either way)."""

import json
import os

import numpy as np
import pytest
import shapes

from wiregrasp_batch.cli import main
from wiregrasp_batch.params import Config, PlanParams
from wiregrasp_batch.pipeline import plan_body, split_bodies
from wiregrasp_batch.planning.bodies import MIN_BODY_FRACTION, body_hash, find_bodies

BOX = (30.0, 20.0, 10.0)
# five boxes: three identical 20 x 20 x 10 (at x = 0, 30 and y = 40), two of other sizes
FIVE = [((0, 0), (20, 20, 10)), ((30, 0), (20, 20, 10)), ((60, 0), (10, 20, 5)),
        ((0, 40), (20, 20, 10)), ((40, 40), (30, 15, 8))]


def five_boxes():
    return np.concatenate([shapes.box(c, s) for c, s in FIVE])


def two_boxes():
    return np.concatenate([shapes.box((0, 0), BOX), shapes.box((50, 0), BOX)])


def run_cli(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_five_boxes_are_five_bodies_ordered_with_their_own_hashes():
    tris = five_boxes()
    split = find_bodies(tris)
    assert len(split.bodies) == 5 and not split.slivers and split.measure == "volume"
    # ordered by the lower corner: x, then y
    lows = [tris[b].reshape(-1, 3).min(axis=0)[:2].tolist() for b in split.bodies]
    assert lows == [[-10, -10], [-10, 30], [20, -10], [25, 32.5], [55, -10]]
    assert split.sizes.tolist() == [4000, 4000, 4000, 3600, 1000]
    hashes = [body_hash(tris[b]) for b in split.bodies]
    assert hashes[0] == hashes[1] == hashes[2]
    assert len(set(hashes)) == 3
    assert all(len(b) == 12 for b in split.bodies)


def test_body_hash_ignores_position_and_triangle_order_but_not_shape():
    a = shapes.box((0, 0), (20, 20, 10))
    moved = shapes.box((137, -42), (20, 20, 10))
    shuffled = a[np.random.default_rng(1).permutation(len(a))]
    rotated_corners = a[:, [1, 2, 0]]  # same triangles, each starting at another corner
    assert body_hash(a) == body_hash(moved) == body_hash(shuffled) == body_hash(rotated_corners)
    assert body_hash(a) != body_hash(shapes.box((0, 0), (20, 20, 10.5)))
    assert body_hash(a) != body_hash(a[:, ::-1])  # the same box inside out


def test_nested_shells_and_slivers():
    """A box with an inner cavity (an inverted box inside it) is one body of two shells; a
    1 mm cube is a sliver (0.025 % of the volume), ignored; a second box is a body."""
    cavity = shapes.box((0, 0), (6, 6, 4))[:, ::-1] + [0, 0, 3]
    sliver = shapes.box((100, 0), (1, 1, 1))
    tris = np.concatenate([shapes.box((0, 0)), cavity, sliver, shapes.box((40, 0))])
    split = find_bodies(tris)
    assert [len(b) for b in split.bodies] == [24, 12] and split.n_shells.tolist() == [2, 1]
    assert len(split.slivers) == 1 and 1.0 < MIN_BODY_FRACTION * 4000
    # a loose part caught inside a closed hollow box is nested too
    hollow = np.concatenate([shapes.box((0, 0), (30, 30, 20)),
                             shapes.box((0, 0), (26, 26, 16))[:, ::-1] + [0, 0, 2],
                             shapes.box((0, 0), (5, 5, 5)) + [0, 0, 4]])
    assert find_bodies(hollow).n_shells.tolist() == [3]


def test_one_body_with_slivers_is_the_whole_file(tmp_path):
    tris = np.concatenate([shapes.square(40.0), shapes.box((100, 0), (1, 1, 1))])
    stl = shapes.write_binary_stl(tmp_path / "one.stl", tris)
    for mode in ("split", "merged"):
        (body,) = split_bodies(stl, Config(plan=PlanParams(bodies=mode)))
        assert body.index is None and body.count == 1 and body.name == ""
        assert np.array_equal(body.triangles, np.asarray(tris, np.float32).astype(np.float64))


def test_two_bodies_plan_each_alone_and_merged_gives_todays_answer(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "two.stl", two_boxes())
    alone = shapes.write_binary_stl(tmp_path / "alone.stl", shapes.box((0, 0), BOX))
    out = tmp_path / "o"
    code, printed, _ = run_cli(capsys, "plan", stl, "--out", out)
    assert code == 0
    assert sorted(os.listdir(out)) == ["bodies.json", "body_0", "body_1"]
    doc = json.loads((out / "bodies.json").read_text())
    assert doc["n_bodies"] == 2 and [b["dir"] for b in doc["bodies"]] == ["body_0", "body_1"]
    assert doc["bodies"][1]["copy_of"] == 0
    # each body is planned as the box alone would be: same points (shifted) and quadruples
    ref = plan_body(split_bodies(alone, Config())[0], Config())
    for k, dx in ((0, 0.0), (1, 0.05)):
        plan = json.loads((out / f"body_{k}" / "plan.json").read_text())
        assert plan["body"]["index"] == k and plan["body"]["count"] == 2
        assert plan["quadruples"] == ref.quadruples.tolist()
        xy = np.array([[c["x_m"], c["y_m"]] for c in plan["candidates"]])
        assert np.allclose(xy - [dx, 0], ref.candidates.xy_m, atol=1e-9)
        assert plan["no_grasp_reason"] is None
    assert "body_1 (copy of body_0): " in printed and "wrote " in printed

    # merged: one part whose centroid lies between the boxes, outside the outline planned
    merged = tmp_path / "m"
    code, printed, _ = run_cli(capsys, "plan", stl, "--out", merged, "--bodies", "merged")
    assert code == 0 and sorted(os.listdir(merged)) == ["candidates.png", "plan.json"]
    plan = json.loads((merged / "plan.json").read_text())
    assert plan["quadruples"] == [] and plan["no_grasp_rule"] == "centroid_outside"
    assert plan["body"] is None
    assert "no grasp: the part's centroid lies outside its offset contour" in printed


def test_a_file_of_one_body_writes_into_out_in_either_mode(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "sq.stl", shapes.square(40.0))
    docs = []
    for mode in ("split", "merged"):
        out = tmp_path / mode
        code, _, _ = run_cli(capsys, "plan", stl, "--out", out, "--bodies", mode)
        assert code == 0 and sorted(os.listdir(out)) == ["candidates.png", "plan.json"]
        docs.append(json.loads((out / "plan.json").read_text()))
    assert docs[0]["quadruples"] == docs[1]["quadruples"] and docs[0]["quadruples"]
    assert docs[0]["candidates"] == docs[1]["candidates"]


def test_run_five_boxes_validates_every_body_on_its_own(tmp_path, capsys):
    pytest.importorskip("mujoco")
    stl = shapes.write_binary_stl(tmp_path / "five.stl", five_boxes())
    out = tmp_path / "o"
    code, printed, _ = run_cli(capsys, "run", stl, "--out", out, "--backend", "mujoco",
                               "--max-combinations", "2", "--lift-s", "0.3", "--settle-s",
                               "0.05", "--trials", "0")
    assert code == 0
    doc = json.loads((out / "bodies.json").read_text())
    assert [b["copy_of"] for b in doc["bodies"]] == [None, 0, 0, None, None]
    for b in doc["bodies"]:
        res = json.loads((out / b["dir"] / "results.json").read_text())
        assert res["body"]["index"] == b["index"] and res["summary"]["n_combinations"] == 2
        assert b["n_combinations"] == 2 and b["n_success"] == res["summary"]["n_success"]
        assert (out / b["dir"] / "plan.json").exists()
        assert (out / b["dir"] / "scene.xml").exists()
        # each body's part is that box alone: its mass is density x its own volume
        size = [s for c, s in FIVE if np.allclose(
            np.array(c) - np.array(s[:2]) / 2, np.array(b["bounds_m"][0][:2]) * 1e3)][0]
        assert res["summary"]["part_mass_kg"] == pytest.approx(4500 * np.prod(size) * 1e-9,
                                                               rel=1e-3)
    assert printed.count("validated") == 5


def test_sweep_has_a_row_per_distinct_body_and_finishes_parts_without_grasps(tmp_path, capsys):
    """five.stl (three identical boxes and two others), two.stl (two identical boxes of yet
    another size) and a gear at the paper's rule (no grasp): five rows, the copies computed
    once, the gear done with its reason; a rerun skips them all."""
    pytest.importorskip("mujoco")
    import sqlite3

    src = tmp_path / "in"
    src.mkdir()
    shapes.write_binary_stl(src / "five.stl", five_boxes())
    shapes.write_binary_stl(src / "two.stl", two_boxes())
    shapes.write_binary_stl(src / "gear.stl", shapes.gear())
    out = tmp_path / "out"
    args = ["sweep", src, "--out", out, "--backend", "mujoco", "--lift-s", "0.3", "--settle-s",
            "0.05", "--max-combinations", "4", "--workers", "1", "--feature-scale-mm", "0",
            "--trials", "0"]
    code, printed, _ = run_cli(capsys, *args)
    assert code == 0
    with sqlite3.connect(out / "results.sqlite") as c:
        rows = c.execute("SELECT path, body, status, n_combinations, no_grasp_reason, sha256 "
                         "FROM parts ORDER BY path, body").fetchall()
        n_comb = c.execute("SELECT COUNT(*) FROM combinations").fetchone()[0]
        paths = c.execute("SELECT COUNT(*) FROM part_paths").fetchone()[0]
    got = [(os.path.basename(p), b, s, n) for p, b, s, n, _, _ in rows]
    assert got == [("five.stl", "body_0", "done", 4), ("five.stl", "body_3", "done", 4),
                   ("five.stl", "body_4", "done", 4), ("gear.stl", None, "done", 0),
                   ("two.stl", "body_0", "done", 4)]
    assert rows[3][4].startswith("every point is convex") and n_comb == 16 and paths == 5
    tris = five_boxes()
    split = find_bodies(tris)
    assert rows[0][5] == body_hash(tris[split.bodies[0]])
    assert "(x3: identical bodies computed once)" in printed
    assert "no grasp: every point is convex" in printed
    assert json.loads((out / "parts" / os.listdir(out / "parts")[0] / "results.json")
                      .read_text())["summary"]
    code, printed, _ = run_cli(capsys, *args)
    assert code == 0 and "0 done, 0 failed, 5 skipped" in printed
