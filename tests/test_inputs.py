"""Bad input gets exit 2 and one line naming the file; unit detection; real parts."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import shapes

from wiregrasp_batch.cli import main
from wiregrasp_batch.planning.part import detect_units


def run_cli(capsys, *args):
    try:
        code = main(list(args))
    except SystemExit as e:  # argparse usage errors
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_error_line(code, err, name):
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and name in lines[0]
    assert "Traceback" not in err


def _bad_files(tmp_path):
    good = shapes.square()
    files = {}
    files["missing"] = str(tmp_path / "nothere.stl")
    folder = tmp_path / "folder.stl"
    folder.mkdir()
    files["folder"] = str(folder)
    (tmp_path / "empty.stl").write_bytes(b"")
    files["empty"] = str(tmp_path / "empty.stl")
    (tmp_path / "random.stl").write_bytes(np.random.default_rng(0).bytes(5000))
    files["random"] = str(tmp_path / "random.stl")
    full = shapes.write_binary_stl(tmp_path / "full.stl", good)
    data = open(full, "rb").read()
    (tmp_path / "truncated.stl").write_bytes(data[: len(data) // 2])
    files["truncated"] = str(tmp_path / "truncated.stl")
    absurd = bytearray(data)
    absurd[80:84] = (4_000_000_000).to_bytes(4, "little")
    (tmp_path / "absurd.stl").write_bytes(bytes(absurd))
    files["absurd count"] = str(tmp_path / "absurd.stl")
    nan = good.copy()
    nan[3, 1, 2] = np.nan
    files["nan"] = shapes.write_binary_stl(tmp_path / "nan.stl", nan)
    inf = good.copy()
    inf[0, 0, 0] = np.inf
    files["inf ascii"] = shapes.write_ascii_stl(tmp_path / "inf.stl", inf)
    degenerate = np.repeat(good[:, :1], 3, axis=1)  # every triangle collapsed to a point
    files["degenerate"] = shapes.write_binary_stl(tmp_path / "degenerate.stl", degenerate)
    sheet = np.array([[[0, 0, 0], [10, 0, 0], [10, 0, 10]], [[0, 0, 0], [10, 0, 10], [0, 0, 10]]])
    files["no projected area"] = shapes.write_binary_stl(tmp_path / "sheet.stl", sheet)
    (tmp_path / "text.stl").write_text("hello, this is not a mesh\n")
    files["text"] = str(tmp_path / "text.stl")
    (tmp_path / "nofacets.stl").write_text("solid x\nendsolid x\n")
    files["ascii without facets"] = str(tmp_path / "nofacets.stl")
    return files


def test_each_bad_input_gives_exit_2_and_one_line(tmp_path, capsys):
    for label, path in _bad_files(tmp_path).items():
        code, _, err = run_cli(capsys, "plan", path, "--out", str(tmp_path / "o"))
        assert_one_error_line(code, err, os.path.basename(path))
        assert label and not (tmp_path / "o" / "plan.json").exists()


@pytest.mark.parametrize("command,args,option", [
    ("plan", ["--n-target", "-5"], "--n-target"),
    ("plan", ["--bitmap-size", "10"], "--bitmap-size"),
    ("plan", ["--wire-diameter-mm", "0"], "--wire-diameter-mm"),
    ("plan", ["--distance-factor", "7"], "--distance-factor"),
    ("plan", ["--min-interval", "100"], "--min-interval"),
    ("plan", ["--pixels-per-mm", "500"], "--pixels-per-mm"),  # part does not fit the bitmap
    ("plan", ["--units", "furlongs"], "--units"),
    ("plan", ["--n-target", "many"], "--n-target"),
    ("run", ["--cpu-tail-worlds", "-1"], "--cpu-tail-worlds"),  # simulation parameters
    ("run", ["--max-worlds", "0"], "--max-worlds"),
    ("run", ["--gpu-min-worlds", "-5"], "--gpu-min-worlds"),
    ("run", ["--solver-iterations", "0"], "--solver-iterations"),
    ("run", ["--timestep-s", "0.5"], "--timestep-s"),
    ("bench", ["--sizes", "0"], "--sizes"),
    ("bench", ["--nstep", "1"], "--nstep"),
    ("bench", ["--lift-s", "0.2"], "--lift-s"),  # refused before any row is measured
])
def test_absurd_parameters_give_exit_2_and_one_line(tmp_path, capsys, command, args, option):
    path = shapes.write_binary_stl(tmp_path / "square.stl", shapes.square())
    part = ["--parts", path] if command == "bench" else [path]
    code, _, err = run_cli(capsys, command, *part, "--out", str(tmp_path / "o"), *args)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and option in err and "Traceback" not in err
    assert not (tmp_path / "o" / "bench.json").exists()


def test_no_traceback_from_a_real_process(tmp_path):
    r = subprocess.run([sys.executable, "-m", "wiregrasp_batch", "plan",
                        str(tmp_path / "missing.stl"), "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip() == f"error: {tmp_path / 'missing.stl'}: no such file"


def test_non_watertight_mesh_is_accepted_with_a_warning(tmp_path, capsys):
    open_box = shapes.square()
    open_box = open_box[np.abs(open_box[:, :, 2] - 10).max(axis=1) > 0]  # drop the top
    path = shapes.write_binary_stl(tmp_path / "open.stl", open_box)
    code, out, err = run_cli(capsys, "plan", path, "--out", str(tmp_path / "o"))
    assert code == 0
    assert "warning:" in err and "watertight" in err
    doc = json.load(open(tmp_path / "o" / "plan.json"))
    assert doc["centroid_source"] == "silhouette_area"
    assert np.allclose(doc["centroid_m"], 0.0, atol=2e-4)


def test_plan_json_and_figure(tmp_path, capsys):
    path = shapes.write_ascii_stl(tmp_path / "l.stl", shapes.l_shape())
    code, out, _ = run_cli(capsys, "plan", path, "--out", str(tmp_path / "o"), "--units", "mm",
                           "--export-grasp", "0")
    assert code == 0
    doc = json.load(open(tmp_path / "o" / "plan.json"))
    for key in ("part", "sha256", "units", "scale_to_m", "offset_m", "centroid_m", "params",
                "candidates", "quadruples", "timings_s"):
        assert key in doc
    assert doc["units"] == "mm" and doc["scale_to_m"] == 1e-3
    assert abs(doc["offset_m"] - 1.5e-3) < 1e-12
    assert len(doc["candidates"]) == 81
    c = doc["candidates"][0]
    assert set(c) == {"x_m", "y_m", "kind", "dir", "turn_deg"}
    # Part frame, not re-centred: the L spans 0..40 mm.
    xs = [c["x_m"] for c in doc["candidates"]]
    assert min(xs) == pytest.approx(-1.5e-3, abs=1e-4) and max(xs) == pytest.approx(41.5e-3,
                                                                                  abs=1e-4)
    assert doc["params"]["plan"]["n_target"] == 80
    assert all(len(q) == 4 for q in doc["quadruples"]) and doc["quadruples"]
    for f in ("candidates.png", "grasp_0.glb", "grasp_0.stl"):
        assert os.path.getsize(tmp_path / "o" / f) > 1000
    # The exported hooks have the simulated geometry: tip axis 0.5 mm + 0.4 mm under the part,
    # tips reaching offset + 3 mm = 4.5 mm from the wire axis.
    import trimesh

    from wiregrasp_batch.params import PlanParams, SceneParams
    from wiregrasp_batch.planning.hooks import hook_geometry

    g = hook_geometry(PlanParams(), SceneParams(), 0.0)
    assert g.tip_z_m == pytest.approx(-0.9e-3) and g.tip_length_m == pytest.approx(4.5e-3)
    merged = trimesh.load(tmp_path / "o" / "grasp_0.stl")
    assert merged.bounds[0, 2] == pytest.approx(g.tip_z_m - g.wire_radius_m, abs=1e-5)


def test_export_grasp_out_of_range(tmp_path, capsys):
    path = shapes.write_binary_stl(tmp_path / "sq.stl", shapes.square())
    code, _, err = run_cli(capsys, "plan", path, "--out", str(tmp_path / "o"),
                           "--export-grasp", "999999")
    assert_one_error_line(code, err, "sq.stl")


@pytest.mark.parametrize("size,unit", [(45.7, "mm"), (304.8, "mm"), (11.4, "mm"), (0.041, "m"),
                                       (0.2286, "m"), (1.3386, "in"), (2.999, "in"), (5.0, "in")])
def test_unit_detection(size, unit):
    assert detect_units([size, size / 2, size / 3]) == unit


def test_units_are_applied(tmp_path, capsys):
    sq = shapes.square(40.0)
    for scale, unit in ((1.0, "mm"), (1e-3, "m"), (1 / 25.4, "in")):
        path = shapes.write_binary_stl(tmp_path / f"sq_{unit}.stl", sq * scale)
        code, out, _ = run_cli(capsys, "plan", path, "--out", str(tmp_path / unit))
        assert code == 0 and f"auto -> {unit}" in out
        doc = json.load(open(tmp_path / unit / "plan.json"))
        xs = [c["x_m"] for c in doc["candidates"]]
        assert max(xs) == pytest.approx(0.0215, abs=1e-4)  # 20 mm + 1.5 mm offset


def test_flat_orientation_rests_on_largest_face(tmp_path, capsys):
    # A 40 x 40 x 10 slab stood on its edge: 'flat' lays it down again.
    slab = shapes.square(40.0, 10.0)[:, :, [0, 2, 1]]  # swap y and z
    path = shapes.write_binary_stl(tmp_path / "edge.stl", slab)
    code, _, _ = run_cli(capsys, "plan", path, "--out", str(tmp_path / "o"), "--units", "mm",
                         "--orientation", "flat")
    assert code == 0
    doc = json.load(open(tmp_path / "o" / "plan.json"))
    xy = np.array([[c["x_m"], c["y_m"]] for c in doc["candidates"]])
    span = xy.max(axis=0) - xy.min(axis=0)
    assert np.allclose(span, 0.043, atol=3e-4)  # 40 x 40 footprint + 2 x 1.5 mm offset


EXPECTED_UNITS = {"trimesh__angle_block.STL": "in", "angle_block.stl": "in",
                  "trimesh__plate_holes.STL": "mm",
                  "trimesh__octagonal_pocket.stl": "m",
                  "pybullet__quadruped_microtaur_fr12_h101.stl": "m",
                  "pybullet__differential_diff_carrier.stl": "mm"}


def test_real_parts_smoke(real_parts, tmp_path, capsys):
    assert len(real_parts) >= 10
    for path in real_parts:
        name = os.path.basename(path)
        out = tmp_path / name
        code, _, err = run_cli(capsys, "plan", path, "--out", str(out))
        assert code == 0, err
        doc = json.load(open(out / "plan.json"))
        assert len(doc["candidates"]) == 81
        if name in EXPECTED_UNITS:
            assert doc["units"] == EXPECTED_UNITS[name]
        usable = {i for i, c in enumerate(doc["candidates"]) if c["kind"] != "convex"}
        assert all(set(q) <= usable for q in doc["quadruples"])
