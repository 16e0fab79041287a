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


def test_one_body_with_slivers_is_the_whole_file(tmp_path, caplog):
    """The slivers are part of the one body, so no "slivers ignored" warning either."""
    tris = np.concatenate([shapes.square(40.0), shapes.box((100, 0), (1, 1, 1))])
    stl = shapes.write_binary_stl(tmp_path / "one.stl", tris)
    for mode in ("split", "merged"):
        (body,) = split_bodies(stl, Config(plan=PlanParams(bodies=mode)))
        assert body.index is None and body.count == 1 and body.name == ""
        assert np.array_equal(body.triangles, np.asarray(tris, np.float32).astype(np.float64))
    assert "slivers ignored" not in caplog.text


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
        xy = np.array([[c["x_m"], c["y_m"]] for c in plan["candidates"]])
        assert np.allclose(xy - [dx, 0], ref.candidates.xy_m, atol=1e-9)
        assert plan["no_grasp_reason"] is None
        assert plan["n_quadruples"] == len(ref.quadruples)
    # body_1 is body_0's plan moved 50 mm: its quadruples are body_0's, listed there once
    first, copy = (json.loads((out / f"body_{k}" / "plan.json").read_text()) for k in (0, 1))
    assert first["quadruples"] == ref.quadruples.tolist() and first["copy_of"] is None
    assert copy["quadruples"] is None and copy["body"]["copy_of"] == 0
    assert copy["copy_of"]["body"] == 0 and copy["copy_of"]["rotation_deg"] == 0
    assert np.allclose(copy["copy_of"]["offset_m"], [0.05, 0, 0], atol=1e-12)
    assert copy["copy_of"]["quadruples_in"] == "body_0/plan.json"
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
    with sqlite3.connect(out / "results.sqlite") as c:
        summary = json.loads(c.execute("SELECT summary_json FROM parts WHERE sha256 = ?",
                                       (rows[0][5],)).fetchone()[0])
    assert summary["copies"] == 3
    assert [(os.path.basename(b["path"]), b["body"]) for b in summary["copy_bodies"]] == [
        ("five.stl", "body_1"), ("five.stl", "body_2")]
    assert "no grasp: every point is convex" in printed
    assert json.loads((out / "parts" / os.listdir(out / "parts")[0] / "results.json")
                      .read_text())["summary"]
    code, printed, _ = run_cli(capsys, *args)
    assert code == 0 and "0 done, 0 failed, 5 skipped" in printed


# Bodies by contact: shells whose surfaces cross or come within --fuse-gap-mm are one part.

GAP_MM = PlanParams().fuse_gap_mm


def test_sunk_boxes_are_one_body_whose_solid_is_their_union(tmp_path):
    """A 20 mm box sunk 5 mm into a 40 mm box: one body of two shells, planned and decomposed
    as their union, whose volume counts the 2000 mm^3 overlap once (16000 + 4000 - 2000)."""
    split = find_bodies(shapes.sunk_boxes(), gap=GAP_MM)
    assert len(split.bodies) == 1 and split.n_shells.tolist() == [2]
    assert [(c.a, c.b, c.kind) for c in split.contacts[0]] == [(0, 1, "cross")]
    assert split.fused == ["union"]
    stl = shapes.write_binary_stl(tmp_path / "sunk.stl", shapes.sunk_boxes())
    (body,) = split_bodies(stl, Config())
    assert body.index is None and body.fused == "union" and body.shells == (0, 1)
    part = plan_body(body, Config()).part
    assert part.watertight
    assert part.trimesh().volume == pytest.approx(18000e-9, rel=1e-9)
    # shells kept apart (no contact test): two bodies, each planned alone
    assert len(find_bodies(shapes.sunk_boxes()).bodies) == 2


def test_a_box_20_mm_away_is_a_second_body():
    split = find_bodies(shapes.sunk_boxes(third_gap_mm=20.0), gap=GAP_MM)
    assert split.n_shells.tolist() == [2, 1] and split.fused == ["union", None]
    assert split.shells == [[0, 1], [2]] and split.contacts[1] == []


@pytest.mark.parametrize("gap_mm, fuse_gap_mm, n_bodies", [(1.0, GAP_MM, 2), (0.05, GAP_MM, 1),
                                                           (0.05, 0.0, 2), (0.0, 0.0, 1)])
def test_boxes_with_a_gap_are_two_bodies_unless_the_gap_fuses_in_print(tmp_path, gap_mm,
                                                                       fuse_gap_mm, n_bodies):
    """Two boxes side by side: 1 mm apart they are two parts; 0.05 mm apart (below the 0.1 mm
    fuse gap) one, unless --fuse-gap-mm 0; touching, one at any fuse gap."""
    stl = shapes.write_binary_stl(tmp_path / "pair.stl", shapes.gapped_boxes(gap_mm))
    bodies = split_bodies(stl, Config(plan=PlanParams(fuse_gap_mm=fuse_gap_mm)))
    assert len(bodies) == n_bodies
    if n_bodies == 1 and gap_mm > 0:  # apart by less than the gap: no solid overlap, no union
        (c,) = bodies[0].contacts
        assert c.kind == "gap" and c.distance == pytest.approx(gap_mm, rel=1e-3)
        assert bodies[0].fused is None


def test_a_plate_with_bolts_touching_it_is_one_part(tmp_path, capsys):
    """Twelve closed shells that only touch (plate, eight bolt heads, a rib, two brackets):
    one part; without the contact test they were twelve. plan.json lists the shells and the
    eleven contacts (all with the plate), and the part's volume is the sum of the twelve."""
    tris = shapes.plate_with_bolts()
    assert len(find_bodies(tris).bodies) == 12
    stl = shapes.write_binary_stl(tmp_path / "plate.stl", tris)
    out = tmp_path / "o"
    code, printed, _ = run_cli(capsys, "plan", stl, "--out", out)
    assert code == 0 and sorted(os.listdir(out)) == ["candidates.png", "plan.json"]
    plan = json.loads((out / "plan.json").read_text())
    assert plan["shells"]["shells"] == list(range(12))
    assert [c["shells"] for c in plan["shells"]["contacts"]] == [[0, k] for k in range(1, 12)]
    assert all(c["distance_mm"] == 0 for c in plan["shells"]["contacts"])
    assert plan["n_quadruples"] > 1000 and plan["watertight"]
    part = plan_body(split_bodies(stl, Config())[0], Config()).part
    assert part.trimesh().volume == pytest.approx(47200e-9, rel=1e-9)


def test_a_finger_of_three_intersecting_shells_is_one_part():
    split = find_bodies(shapes.finger(), gap=GAP_MM)
    assert split.n_shells.tolist() == [3] and split.fused == ["union"]
    import trimesh

    union = trimesh.Trimesh(**trimesh.triangles.to_kwargs(split.triangles[0]))
    # bar 5760 + block 5376 + pad 400, less the block's 960 and the pad's 200 inside the bar
    assert union.is_volume and union.volume == pytest.approx(10376.0, rel=1e-9)


def test_an_open_shell_touching_a_box_joins_it():
    """FCL measures triangle soups: a box without its top (an open shell) standing on a closed
    box is one part with it; the two are kept side by side (an open shell has no solid to
    join) and the body's sizes are areas."""
    open_box = shapes.box((0, 0), (10, 10, 10))[2:] + [0, 0, 10]  # top face's 2 triangles gone
    tris = np.concatenate([shapes.box((0, 0), (40, 40, 10)), open_box])
    split = find_bodies(tris, gap=GAP_MM)
    assert split.n_shells.tolist() == [2] and split.fused == [None] and split.measure == "area"


def test_bodies_json_says_which_shells_were_merged(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "three.stl", shapes.sunk_boxes(third_gap_mm=20.0))
    out = tmp_path / "o"
    code, _, _ = run_cli(capsys, "plan", stl, "--out", out)
    assert code == 0
    rows = json.loads((out / "bodies.json").read_text())["bodies"]
    assert [(r["shells"], r["fused"], r["n_shells"]) for r in rows] == [([0, 1], "union", 2),
                                                                       ([2], None, 1)]
    assert rows[0]["contacts"] == [{"shells": [0, 1], "kind": "cross", "distance_mm": 0.0}]


def test_given_placements_take_the_whole_file_read_once(tmp_path, monkeypatch):
    """Given placements (``validate --grasps``) validate the whole file: a file of two bodies
    is its triangles as they are, a file of one body with crossing shells their union (as
    ``plan`` makes it); the file is read once either way."""
    import wiregrasp_batch.pipeline as pipeline

    reads = []
    real = pipeline.read_stl
    monkeypatch.setattr(pipeline, "read_stl", lambda p, *a: reads.append(p) or real(p, *a))
    hooks = (np.zeros((1, 4, 2)), np.tile([1.0, 0.0], (1, 4, 1)))
    two = shapes.write_binary_stl(tmp_path / "two.stl", two_boxes())
    prep = pipeline.prepare(two, Config(), placements=hooks, decompose=False)
    assert len(reads) == 1 and len(prep.part.faces) == len(two_boxes())
    crossing = np.concatenate([shapes.box((0, 0), BOX), shapes.box((10, 0), BOX)])
    one = shapes.write_binary_stl(tmp_path / "one.stl", crossing)
    prep = pipeline.prepare(one, Config(), placements=hooks, decompose=False)
    # the union: 40 x 20 x 10 mm (the two boxes side by side would count their overlap twice)
    assert len(reads) == 2 and prep.part.trimesh().volume == pytest.approx(8e-6, rel=1e-6)
