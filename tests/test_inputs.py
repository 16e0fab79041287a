"""Bad input gets exit 2 and one line ``error: <file>: <message>``; unit detection; real
parts."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import shapes
from helpers import assert_error_line, run_cli

from wiregrasp_batch.planning.part import detect_units

NOT_STL = "not an STL file (neither a binary STL nor ASCII 'solid ... facet')"


def _bad_files(tmp_path):
    """label -> (path, the message its error line must give)."""
    good = shapes.square()
    files = {}
    files["missing"] = (str(tmp_path / "nothere.stl"), "no such file")
    folder = tmp_path / "folder.stl"
    folder.mkdir()
    files["folder"] = (str(folder), "is a folder, not an STL file")
    (tmp_path / "empty.stl").write_bytes(b"")
    files["empty"] = (str(tmp_path / "empty.stl"), "file is empty")
    (tmp_path / "random.stl").write_bytes(np.random.default_rng(0).bytes(5000))
    files["random"] = (str(tmp_path / "random.stl"), NOT_STL)
    full = shapes.write_binary_stl(tmp_path / "full.stl", good)
    data = open(full, "rb").read()
    (tmp_path / "truncated.stl").write_bytes(data[: len(data) // 2])
    files["truncated"] = (str(tmp_path / "truncated.stl"),
                          f"truncated binary STL: header says {len(good)} triangles "
                          f"({len(data)} bytes), file has {len(data) // 2} bytes")
    absurd = bytearray(data)
    absurd[80:84] = (4_000_000_000).to_bytes(4, "little")
    (tmp_path / "absurd.stl").write_bytes(bytes(absurd))
    files["absurd count"] = (str(tmp_path / "absurd.stl"), "absurd triangle count 4000000000 in "
                                                           "the binary header (limit 20000000)")
    nan = good.copy()
    nan[3, 1, 2] = np.nan
    non_finite = f"1 of {len(good)} triangles have NaN or infinite coordinates"
    files["nan"] = (shapes.write_binary_stl(tmp_path / "nan.stl", nan), non_finite)
    inf = good.copy()
    inf[0, 0, 0] = np.inf
    files["inf ascii"] = (shapes.write_ascii_stl(tmp_path / "inf.stl", inf), non_finite)
    degenerate = np.repeat(good[:, :1], 3, axis=1)  # every triangle collapsed to a point
    files["degenerate"] = (shapes.write_binary_stl(tmp_path / "degenerate.stl", degenerate),
                           f"all {len(good)} triangles are degenerate (zero area)")
    sheet = np.array([[[0, 0, 0], [10, 0, 0], [10, 0, 10]], [[0, 0, 0], [10, 0, 10], [0, 0, 10]]])
    files["no projected area"] = (shapes.write_binary_stl(tmp_path / "sheet.stl", sheet),
                                  "the part's projection onto XY has no area")
    (tmp_path / "text.stl").write_text("hello, this is not a mesh\n")
    files["text"] = (str(tmp_path / "text.stl"), NOT_STL)
    (tmp_path / "nofacets.stl").write_text("solid x\nendsolid x\n")
    files["ascii without facets"] = (str(tmp_path / "nofacets.stl"), NOT_STL)
    return files


def test_each_bad_input_gives_exit_2_and_one_line(tmp_path, capsys):
    for label, (path, message) in _bad_files(tmp_path).items():
        code, _, err = run_cli(capsys, "plan", path, "--out", tmp_path / "o")
        assert code == 2, label
        assert_error_line(code, err, path, message)
        assert not (tmp_path / "o").exists(), label  # nothing written


# (command, options, what the line names, its message); "part": the STL, "out": --out (bench
# has no part), "prog": argparse's usage errors, which name the command.
BAD_PARAMETERS = [
    ("plan", ["--n-target", "-5"], "part", "--n-target must be between 7 and 2000, got -5"),
    ("plan", ["--bitmap-size", "10"], "part", "--bitmap-size must be between 64 and 20000, "
                                              "got 10"),
    ("plan", ["--wire-diameter-mm", "0"], "part", "--wire-diameter-mm must be between 0.05 and "
                                                  "20.0, got 0.0"),
    ("plan", ["--distance-factor", "7"], "part", "--distance-factor must be in (0, 1], got 7.0"),
    ("plan", ["--min-interval", "100"], "part", "--min-interval must be between 1 and 20, "
                                                "got 100"),
    ("plan", ["--pixels-per-mm", "500"], "part",  # the part does not fit the bitmap
     "part plus offset does not fit a 2500-pixel bitmap at 500 px/mm; use --pixels-per-mm "
     "<= 58 or a larger --bitmap-size"),
    ("plan", ["--units", "furlongs"], "prog", "argument --units: invalid choice: 'furlongs' "
                                              "(choose from 'auto', 'mm', 'm', 'in')"),
    ("plan", ["--n-target", "many"], "prog", "argument --n-target: invalid int value: 'many'"),
    ("run", ["--cpu-tail-worlds", "-1"], "part",  # simulation parameters
     "--cpu-tail-worlds must be between 0 and 4194304, got -1"),
    ("run", ["--max-worlds", "0"], "part", "--max-worlds must be between 1 and 4194304, got 0"),
    ("run", ["--gpu-min-worlds", "-5"], "part", "--gpu-min-worlds must be between 0 and "
                                                "4194304, got -5"),
    ("run", ["--solver-iterations", "0"], "part", "--solver-iterations must be between 1 and "
                                                  "1000, got 0"),
    ("run", ["--timestep-s", "0.5"], "part", "--timestep-s must be between 1e-05 and 0.02, "
                                             "got 0.5"),
    ("sweep", ["--ahead", "-1"], "out", "--ahead must be between 0 and 256, got -1"),
    ("bench", ["--sizes", "0"], "out", "--sizes must be between 1 and 4194304, got 0"),
    ("bench", ["--nstep", "1"], "out", "--nstep must be between 2 and 10000000, got 1"),
    ("bench", ["--lift-s", "0.2"], "out",  # refused before any row is measured
     "--lift-s the hooks rise only 10 mm; at least 11 mm (twice fall threshold + tip gap) is "
     "needed to judge a grasp"),
]


@pytest.mark.parametrize("command,args,names,message", BAD_PARAMETERS,
                         ids=[f"{c} {a[0]}" for c, a, _, _ in BAD_PARAMETERS])
def test_absurd_parameters_give_exit_2_and_one_line(tmp_path, capsys, command, args, names,
                                                    message):
    path = shapes.write_binary_stl(tmp_path / "square.stl", shapes.square())
    part = ["--parts", path] if command == "bench" else [path]
    out = tmp_path / "o"
    code, _, err = run_cli(capsys, command, *part, "--out", out, *args)
    where = {"part": path, "out": out, "prog": f"wiregrasp_batch {command}"}[names]
    assert_error_line(code, err, where, message)
    assert not out.exists()  # nothing written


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
    assert err == (f"warning: {path}: mesh is not watertight: centroid from the silhouette's "
                   "area, not the centre of mass\n")
    doc = json.load(open(tmp_path / "o" / "plan.json"))
    assert doc["centroid_source"] == "silhouette_area"
    assert np.allclose(doc["centroid_m"], 0.0, atol=2e-4)


@pytest.mark.parametrize("size,unit", [(45.7, "mm"), (304.8, "mm"), (11.4, "mm"), (0.041, "m"),
                                       (0.2286, "m"), (0.35, "m"), (1.3386, "in"), (2.999, "in"),
                                       (5.0, "in"), (1.2, "in")])
def test_unit_detection(size, unit):
    """The shipped parts' sizes (and a 350 mm metre file, a 30 mm inch file) read in their
    units, none ambiguous."""
    from wiregrasp_batch.planning.part import ambiguous_units

    assert detect_units([size, size / 2, size / 3]) == unit
    assert ambiguous_units([size, size / 2, size / 3]) is None


def test_the_shipped_parts_read_in_their_units():
    """Every part of scenes/parts (copies of the project's real parts) and the example, by
    --units auto:
    the unit SOURCES.md and examples/README.md give (metres, inches, millimetres)."""
    from wiregrasp_batch.planning.loading import read_stl

    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    folder = os.path.join(root, "scenes", "parts")
    want = {"trimesh__angle_block.STL": "in", "trimesh__octagonal_pocket.stl": "m",
            "pybullet__quadruped_microtaur_fr12_h101.stl": "m",
            "pybullet__quadruped_microtaur_fr13_s102.stl": "mm",
            "pybullet__differential_diff_carrier.stl": "mm",
            "pybullet__differential_diff_side.stl": "mm", "trimesh__plate_holes.STL": "mm",
            "trimesh__torus.STL": "in", "trimesh__idler_riser.STL": "in",
            "trimesh__featuretype.STL": "in"}
    files = {f: os.path.join(folder, f) for f in os.listdir(folder)}
    files["angle_block.stl"] = os.path.join(root, "examples", "angle_block.stl")
    want["angle_block.stl"] = "in"
    assert set(want) <= set(files)
    for name, unit in want.items():
        tris = read_stl(files[name]).triangles
        assert detect_units(np.ptp(tris.reshape(-1, 3), axis=0)) == unit, name


def test_ambiguous_units_are_refused_naming_both_readings(tmp_path, capsys):
    """An 812 mm plate written in metres reads as 20.6 mm in inches too: plan and run refuse
    it in one line with both readings (exit 2) unless --units says which; a sweep gives that
    file an error row saying why and goes on."""
    plate = shapes.box(size=(0.8119, 0.4, 0.02))
    path = shapes.write_binary_stl(tmp_path / "plate.stl", plate)
    for command in ("plan", "run"):
        code, out, err = run_cli(capsys, command, path, "--out", tmp_path / "o")
        said = assert_error_line(code, err, path)
        assert said == ("--units auto is ambiguous: the part is 0.8119 across in file units, "
                        "20.6 mm in inches or 811.9 mm in metres; give --units in or --units m")
        assert not (tmp_path / "o").exists()
    code, out, err = run_cli(capsys, "plan", path, "--out", tmp_path / "o", "--units", "m")
    assert code == 0, err
    assert json.load(open(tmp_path / "o" / "plan.json"))["units"] == "m"
    folder = tmp_path / "in"
    folder.mkdir()
    shapes.write_binary_stl(folder / "plate.stl", plate)
    code, out, err = run_cli(capsys, "sweep", folder, "--out", tmp_path / "s", "--quiet",
                             "--workers", "1")
    assert code == 1
    assert "plate.stl ERROR --units auto is ambiguous: the part is 0.8119 across" in " ".join(
        out.split())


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


EXPECTED_UNITS = {"trimesh__angle_block.STL": "in",
                  "trimesh__plate_holes.STL": "mm",
                  "trimesh__octagonal_pocket.stl": "m",
                  "pybullet__quadruped_microtaur_fr12_h101.stl": "m",
                  "pybullet__differential_diff_carrier.stl": "mm"}


def test_real_parts_smoke(real_parts, tmp_path, capsys):
    assert len(real_parts) >= 10
    assert set(EXPECTED_UNITS) <= {os.path.basename(p) for p in real_parts}
    for path in real_parts:
        name = os.path.basename(path)
        out = tmp_path / name
        code, _, err = run_cli(capsys, "plan", path, "--out", str(out))
        assert code == 0, err
        doc = json.load(open(out / "plan.json"))
        assert len(doc["candidates"]) == 81
        if name in EXPECTED_UNITS:  # all of them are there (above)
            assert doc["units"] == EXPECTED_UNITS[name]
        usable = {i for i, c in enumerate(doc["candidates"]) if c["kind"] != "convex"}
        assert all(set(q) <= usable for q in doc["quadruples"])
