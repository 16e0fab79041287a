"""Copies of a body inside a file (translated, and turned about z) are planned and validated
once; each copy's plan and results are the first's, moved onto it."""

import json
import math
import os

import numpy as np
import pytest
import shapes
from helpers import SHORT_ARGS, run_cli

from wiregrasp_batch.params import Config, PlanParams
from wiregrasp_batch.pipeline import move_plan_to, plan_body, split_bodies
from wiregrasp_batch.planning.copies import find_copies

SCHEMAS = os.path.join(os.path.dirname(__file__), os.pardir, "docs", "schema")

L = shapes.l_shape()  # no symmetry: a turn of it is told apart from the L itself


def f32(tris):
    """Triangles as a binary STL stores them."""
    return np.asarray(tris, np.float32).astype(np.float64)


def test_translated_and_turned_copies_are_found_mirrored_and_resized_ones_are_not():
    bodies = [f32(t) for t in (
        L, shapes.rotate_z(L, 37.0) + [100, 0, 0],
        L[:, ::-1] * [-1, 1, 1] + [0, 100, 0],  # its mirror image (outward faces kept)
        L + [200, 33.3, 0],  # an offset float32 cannot hold: copies within its rounding
        shapes.box((0, 0), (20, 20, 10)), shapes.box((0, 0), (20, 20, 10.01)) + [50, -50, 0],
        shapes.rotate_z(shapes.box((0, 0), (20, 20, 10)), 30.0) + [100, -50, 0])]
    got = find_copies(bodies)
    assert [f for f, _ in got] == [None, 0, None, 0, None, None, 4]
    assert math.degrees(got[1][1].rotation_rad) == pytest.approx(37.0, abs=1e-4)
    assert got[3][1].rotation_rad == 0.0
    # a square turned by 30 degrees is the square turned by 30 (mod 90)
    assert math.degrees(got[6][1].rotation_rad) % 90 == pytest.approx(30.0, abs=1e-4)
    # the motion lays every vertex of the first on the copy's
    for k in (1, 3, 6):
        f, m = got[k]
        moved = m.apply(bodies[f].reshape(-1, 3))
        d = np.linalg.norm(moved[:, None] - bodies[k].reshape(-1, 3)[None], axis=2).min(axis=1)
        assert d.max() < 1e-4


def test_a_turned_gear_is_a_copy():
    """A toothed rim turned by 4.5 degrees (half a tooth): round second moments, so the turn
    comes from its farthest vertices."""
    rim = shapes.toothed_rim(teeth=40)
    (_, first), (f, m) = find_copies([f32(rim), f32(shapes.rotate_z(rim, 4.5) + [150, 0, 0])])
    assert first is None and f == 0
    assert (math.degrees(m.rotation_rad) - 4.5) % 9.0 == pytest.approx(0.0, abs=1e-4)


def test_a_copys_plan_is_the_first_plan_moved_onto_it(tmp_path):
    """An L, the L moved 60 mm, the L turned by 37 degrees, a square: the moved candidates lie
    on each copy's own offset contour (planned here on its own for the check), pointing along
    its own inward normals, and the quadruples are the first's."""
    tris = np.concatenate([L, L + [0, 60, 0], shapes.rotate_z(L, 37.0) + [100, 0, 0],
                           shapes.square(20) + [200, 0, 0]])
    stl = shapes.write_binary_stl(tmp_path / "plate.stl", tris)
    bodies = split_bodies(stl, Config())
    assert [b.copy_of for b in bodies] == [None, 0, 0, None]  # ordered by lower corner
    cfg = Config(plan=PlanParams(units="mm"))
    first = plan_body(bodies[0], cfg)
    for copy in bodies[1:3]:
        moved = move_plan_to(first, copy)
        own = plan_body(copy, cfg)
        d = np.linalg.norm(moved.candidates.xy_m[:, None] - own.contour_xy_m[None], axis=2)
        assert d.min(axis=1).max() < 2 * own.frame.pixel_m
        nearest = np.argmin(np.linalg.norm(moved.candidates.xy_m[:, None]
                                           - own.candidates.xy_m[None], axis=2), axis=1)
        flat = moved.candidates.kind == 1  # on a straight side both give its normal
        dots = np.sum(moved.candidates.dir_xy * own.candidates.dir_xy[nearest], axis=1)
        assert np.median(dots[flat]) > 0.999
        assert np.array_equal(moved.quadruples, first.quadruples)
        assert moved.part.bounds_m == pytest.approx(own.part.bounds_m, abs=1e-6)
        assert moved.part.trimesh().volume == pytest.approx(own.part.trimesh().volume)


def test_300_copies_are_planned_once(tmp_path, capsys, monkeypatch):
    """300 translated 5 mm cubes: one plan, 299 copies of it moved (each copy's plan.json
    lists its moved candidates; its quadruples are body_0's)."""
    import wiregrasp_batch.pipeline as pipeline

    calls = []
    real = pipeline.plan_body
    monkeypatch.setattr(pipeline, "plan_body", lambda *a, **k: calls.append(1) or real(*a, **k))
    stl = shapes.write_binary_stl(tmp_path / "many.stl", shapes.copies(300))
    out = tmp_path / "o"
    code, printed, _ = run_cli(capsys, "plan", stl, "--out", out)
    assert code == 0 and len(calls) == 1
    doc = json.loads((out / "bodies.json").read_text())
    assert doc["n_bodies"] == 300 and [r["copy_of"] for r in doc["bodies"]] == [None] + [0] * 299
    assert "300 bodies, 299 of them copies of another (computed once, moved)" in printed
    first = json.loads((out / "body_0" / "plan.json").read_text())
    last = json.loads((out / "body_299" / "plan.json").read_text())
    off = np.array(last["copy_of"]["offset_m"])
    assert off == pytest.approx([0.19, 0.14, 0.0], abs=1e-9)
    xy0 = np.array([[c["x_m"], c["y_m"]] for c in first["candidates"]])
    xy1 = np.array([[c["x_m"], c["y_m"]] for c in last["candidates"]])
    assert np.allclose(xy1, xy0 + off[:2], atol=1e-9)
    assert last["quadruples"] is None and last["n_quadruples"] == len(first["quadruples"]) > 0
    assert (out / "body_299" / "candidates.png").read_bytes() == \
        (out / "body_0" / "candidates.png").read_bytes()


def test_run_validates_a_turned_copy_once_and_moves_its_results(tmp_path, capsys, monkeypatch):
    """A box and a copy turned by 30 degrees: one validation; the copy's results.json has the
    first's verdicts with its hooks carried by the motion, and its scene.xml puts the part and
    the hooks there."""
    pytest.importorskip("mujoco")
    import mujoco

    import wiregrasp_batch.pipeline as pipeline

    calls = []
    real = pipeline.validate
    monkeypatch.setattr(pipeline, "validate", lambda *a, **k: calls.append(1) or real(*a, **k))
    box = shapes.box((0, 0), (30, 20, 10))
    stl = shapes.write_binary_stl(tmp_path / "two.stl", np.concatenate(
        [box, shapes.rotate_z(box, 30.0, (0, 0)) + [60, 0, 0]]))
    out = tmp_path / "o"
    code, printed, _ = run_cli(capsys, "run", stl, "--out", out, "--backend", "mujoco",
                               "--max-combinations", "3", "--trials", "0", *SHORT_ARGS)
    assert code == 0 and len(calls) == 1, printed
    rows = json.loads((out / "bodies.json").read_text())["bodies"]
    assert rows[1]["copy_of"] == 0
    assert rows[1]["moved_by"]["rotation_deg"] % 90 == pytest.approx(30.0, abs=1e-4)
    a, b = (json.loads((out / f"body_{k}" / "results.json").read_text()) for k in (0, 1))
    assert [c["verdict"] for c in a["combinations"]] == [c["verdict"] for c in b["combinations"]]
    assert b["body"]["copy_of"] == 0 and any("a copy of body_0" in n
                                             for n in b["summary"]["notes"])
    turn = math.radians(rows[1]["moved_by"]["rotation_deg"])
    off = np.array(rows[1]["moved_by"]["offset_m"])
    rot = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    for ca, cb in zip(a["combinations"], b["combinations"], strict=True):
        for ha, hb in zip(ca["hooks"], cb["hooks"], strict=True):
            assert rot @ [ha["x_m"], ha["y_m"]] + off[:2] == pytest.approx(
                [hb["x_m"], hb["y_m"]], abs=1e-9)
            assert math.remainder(hb["yaw_rad"] - ha["yaw_rad"] - turn, 2 * math.pi) == \
                pytest.approx(0.0, abs=1e-9)
    # the copy's scene: the part stands where the copy is, the hooks at its moved grasp
    m = mujoco.MjModel.from_xml_path(str(out / "body_1" / "scene.xml"))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    pts = np.concatenate([d.geom_xpos[g][None] for g in range(m.ngeom)
                          if m.geom_bodyid[g] == m.body("part").id])
    assert pts[:, 0].min() > 0.03  # the part's pieces are at the copy's place (x ~ 60 mm)
    hook = b["best"]["hooks"][0]
    assert d.xpos[m.body("hook0").id][:2] == pytest.approx([hook["x_m"], hook["y_m"]], abs=1e-6)
    # the copy's answer: the first's grasp number, its hooks moved, the STL's frame where the
    # copy lies (as printed, in mm: the part frame x 1000), and best_grasp.json holds them
    assert [c["grasp"] for c in a["combinations"]] == [c["grasp"] for c in b["combinations"]]
    assert b["best"]["grasp"] == a["best"]["grasp"] and b["no_best"] is None
    for ha, hb in zip(a["best"]["hooks"], b["best"]["hooks"], strict=True):
        assert rot @ [ha["x_m"], ha["y_m"]] + off[:2] == pytest.approx(
            [hb["x_m"], hb["y_m"]], abs=1e-9)
        assert [hb["stl"]["x"], hb["stl"]["y"]] == pytest.approx(
            [1e3 * hb["x_m"], 1e3 * hb["y_m"]], abs=1e-6)
        assert hb["stl"]["x"] > 30  # the copy stands at x ~ 60 mm in the file
    sent = json.loads((out / "body_1" / "best_grasp.json").read_text())
    assert sent["grasps"][0]["hooks"] == b["best"]["hooks"]
    assert sent["part"]["body"]["name"] == "body_1"
    check_schemas(out / "body_1")


def check_schemas(folder):
    """A copy's plan.json and results.json follow the JSON Schemas of docs/schema."""
    jsonschema = pytest.importorskip("jsonschema")
    for name in ("plan", "results"):
        with open(os.path.join(SCHEMAS, f"{name}.schema.json")) as f:
            schema = json.load(f)
        jsonschema.validate(json.loads((folder / f"{name}.json").read_text()), schema)


def test_a_copy_of_a_part_without_a_grasp_to_send_has_none(tmp_path, capsys):
    """Tips too short to reach under a box: every grasp falls. Its translated copy has no best
    grasp either (``best: null``, the first's ``no_best``), the first's failures.png and no
    best_grasp.json; run exits 3."""
    box = shapes.box((0, 0), (30, 20, 10))
    stl = shapes.write_binary_stl(tmp_path / "two.stl", np.concatenate([box, box + [60, 0, 0]]))
    out = tmp_path / "o"
    code, printed, _ = run_cli(capsys, "run", stl, "--out", out, "--backend", "mujoco",
                               "--max-combinations", "2", "--trials", "0", "--tip-length-mm",
                               "0.2", *SHORT_ARGS)
    assert code == 3, printed
    rows = json.loads((out / "bodies.json").read_text())["bodies"]
    assert rows[1]["copy_of"] == 0 and [r["best_grasp"] for r in rows] == [None, None]
    a, b = (json.loads((out / f"body_{k}" / "results.json").read_text()) for k in (0, 1))
    assert a["best"] is None and b["best"] is None and b["no_best"] == a["no_best"]
    assert b["no_best"]["counts"]["fall"] == 2
    assert (out / "body_1" / "failures.png").read_bytes() == \
        (out / "body_0" / "failures.png").read_bytes()
    assert not (out / "body_1" / "best_grasp.json").exists()
    assert not (out / "body_1" / "best_grasp.png").exists()
    check_schemas(out / "body_1")


def test_a_sweep_computes_a_turned_copy_as_its_first_body(tmp_path):
    """The sweep keys a part by its mesh hash; a turned copy's hash differs, yet it is the
    first body's part (its row then lists the copy)."""
    from wiregrasp_batch.sweep.jobs import file_parts
    from wiregrasp_batch.sweep.store import Store

    box = shapes.box((0, 0), (30, 20, 10))
    stl = shapes.write_binary_stl(tmp_path / "two.stl", np.concatenate(
        [box, shapes.rotate_z(box, 30.0) + [60, 0, 0], shapes.square(20) + [120, 0, 0]]))
    store = Store(str(tmp_path / "results.sqlite"))
    try:
        parts = file_parts(stl, "filehash", Config(), store, "params")
    finally:
        store.close()
    bodies = split_bodies(stl, Config())
    assert bodies[1].sha256 != bodies[0].sha256 and bodies[1].copy_of == 0
    assert [p[:3] for p in parts] == [(bodies[0].sha256, 0, 0), (bodies[0].sha256, 0, 1),
                                      (bodies[2].sha256, 2, 2)]


def test_a_sweep_splits_a_file_once(tmp_path, monkeypatch):
    """The driver splits a file of several bodies once; a worker plans a job's body as the
    driver split it, checking only that the file still holds what was split (a file changed
    since is found again)."""
    import wiregrasp_batch.pipeline as pipeline
    from wiregrasp_batch.params import SimParams
    from wiregrasp_batch.planning.loading import file_sha256
    from wiregrasp_batch.sweep import tasks
    from wiregrasp_batch.sweep.jobs import file_parts
    from wiregrasp_batch.sweep.store import Store

    box = shapes.box((0, 0), (30, 20, 10))
    stl = shapes.write_binary_stl(tmp_path / "three.stl", np.concatenate(
        [box, box + [60, 0, 0], shapes.square(20) + [120, 0, 0]]))
    calls = []
    real = pipeline.split_bodies
    monkeypatch.setattr(pipeline, "split_bodies", lambda *a, **k: calls.append(1) or real(*a, **k))
    store = Store(str(tmp_path / "results.sqlite"))
    try:
        parts = file_parts(stl, file_sha256(stl), Config(), store, "params")
    finally:
        store.close()
    assert len(calls) == 1 and [(p.index, p.own) for p in parts] == [(0, 0), (0, 1), (2, 2)]
    assert parts[1].body is parts[0].body  # the copy's part is its first body
    config = Config(sim=SimParams(max_combinations=2))
    out = str(tmp_path / "out" / "parts" / "three_body_2")
    ready = tasks.prepare_part(stl, config, None, out, parts[2].body, parts[2].sha256)
    assert ready.error is None and ready.prepared.sha256 == parts[2].sha256
    assert len(calls) == 1 and ready.prepared.n_grasps == 2
    assert json.loads(open(os.path.join(out, "plan.json")).read())["body"]["index"] == 2
    shapes.write_binary_stl(stl, shapes.square(44.0))  # the file changes after its split
    assert tasks.prepare_part(stl, config, None, out, parts[2].body, parts[2].sha256).changed
    assert len(calls) == 1


def test_a_turned_copy_laid_flat_rests_on_the_first_ones_face(tmp_path):
    """--orientation flat: an L plate standing on its edge, and a copy turned by 37 degrees.
    The copy's part is its own triangles under its plan's orientation transform (the first's,
    turned with it: the same face down), so its moved plan is a plan of the copy."""
    stand = shapes.l_shape(40, 15, 6)[..., [0, 2, 1]] * [1, -1, 1]
    stand = stand[:, ::-1]  # the same solid stood up (outward faces kept)
    stl = shapes.write_binary_stl(tmp_path / "stand.stl", np.concatenate(
        [stand, shapes.rotate_z(stand, 37.0) + [100, 0, 0]]))
    cfg = Config(plan=PlanParams(units="mm", orientation="flat"))
    first, copy = split_bodies(stl, cfg)
    assert copy.copy_of == 0
    p0 = plan_body(first, cfg)
    assert not np.allclose(p0.part.transform, np.eye(4))  # laid down
    moved = move_plan_to(p0, copy)
    own = (copy.triangles.reshape(-1, 3) * 1e-3) @ moved.part.transform[:3, :3].T
    d = np.linalg.norm(moved.part.vertices[:, None] - own[None], axis=2).min(axis=1)
    assert d.max() < 1e-7
    assert np.ptp(moved.part.vertices[:, 2]) == pytest.approx(0.006, abs=1e-7)  # lying flat
