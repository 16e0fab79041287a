"""The command line: each command's outputs on small parts."""

import json
import os
import re

import pytest
import shapes
from helpers import SHORT_ARGS, assert_error_line, known_placements, run_cli, write_box

from wiregrasp_batch.params import PlanParams, SceneParams

# ---- plan, run, validate on small parts ----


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

    from wiregrasp_batch.planning.hooks import hook_geometry

    g = hook_geometry(PlanParams(), SceneParams(), 0.0)
    assert g.tip_z_m == pytest.approx(-0.9e-3) and g.tip_length_m == pytest.approx(4.5e-3)
    merged = trimesh.load(tmp_path / "o" / "grasp_0.stl")
    assert merged.bounds[0, 2] == pytest.approx(g.tip_z_m - g.wire_radius_m, abs=1e-5)


def test_export_grasp_out_of_range(tmp_path, capsys):
    path = shapes.write_binary_stl(tmp_path / "sq.stl", shapes.square())
    code, _, err = run_cli(capsys, "plan", path, "--out", str(tmp_path / "o"),
                           "--export-grasp", "999999")
    said = assert_error_line(code, err, path)
    m = re.fullmatch(r"--export-grasp 999999: the plan has (\d+) quadruples \(valid: 0\.\.(\d+)\)",
                     said)
    assert m and int(m[2]) == int(m[1]) - 1, said
    assert not (tmp_path / "o" / "plan.json").exists()


def test_validate_command_with_grasps_json(tmp_path, capsys):
    pytest.importorskip("mujoco")
    stl = write_box(tmp_path)
    xy, d = known_placements()
    grasps = [[{"x_m": float(xy[k, h, 0]), "y_m": float(xy[k, h, 1]),
                "dir": [float(d[k, h, 0]), float(d[k, h, 1])]} for h in range(4)]
              for k in range(3)]
    gj = tmp_path / "grasps.json"
    gj.write_text(json.dumps(grasps))
    out = tmp_path / "out"
    code, printed, _ = run_cli(capsys, "validate", stl, "--grasps", gj, "--out", out,
                               "--backend", "mujoco", *SHORT_ARGS, "--cache-dir", tmp_path / "c")
    assert code == 0
    doc = json.load(open(out / "results.json"))
    verdicts = [c["verdict"] for c in doc["combinations"]]
    assert verdicts[0] == "success" and verdicts[1] != "success" and verdicts[2] == "fall"
    s = doc["summary"]
    assert s["n_combinations"] == 3 and s["n_success"] == 1 and s["backend"] == "mujoco"
    assert (out / "scene.xml").exists() and (out / "combinations.csv").exists()
    import mujoco

    mujoco.MjModel.from_xml_path(str(out / "scene.xml"))  # the exported scene opens
    assert re.search(r"^  number of success combinations +1$", printed, re.M), printed
    assert list((tmp_path / "c" / "coacd").glob("*.npz"))  # --cache-dir is where it decomposed


def test_bad_grasps_json_is_one_line(tmp_path, capsys):
    stl = write_box(tmp_path)
    gj = tmp_path / "g.json"
    gj.write_text('[[{"x_m": 0}]]')
    code, _, err = run_cli(capsys, "validate", stl, "--grasps", gj, "--out", tmp_path / "o")
    assert_error_line(code, err, gj, "grasp 0: must be a list of four hooks")


def test_lift_too_short_to_judge_is_rejected(tmp_path, capsys):
    stl = write_box(tmp_path)
    code, _, err = run_cli(capsys, "run", stl, "--out", tmp_path / "o", "--lift-s", "0.12",
                           "--backend", "mujoco")
    assert_error_line(code, err, stl, "--lift-s the hooks rise only 2 mm; at least 11 mm "
                                      "(twice fall threshold + tip gap) is needed to judge a grasp")


def test_run_command_on_a_box_reports_the_subset(tmp_path, capsys):
    """`run` end to end (default backend, short lift): plans a box, validates a seeded subset,
    writes results whose summary says how many of the valid quadruples were validated. The
    default backend is CUDA where there is a GPU, else MuJoCo C on all cores."""
    pytest.importorskip("mujoco")
    stl = write_box(tmp_path)
    out = tmp_path / "o"
    code, printed, _ = run_cli(capsys, "run", stl, "--out", out, *SHORT_ARGS,
                               "--max-combinations", "3")
    assert code == 0
    s = json.loads((out / "results.json").read_text())["summary"]
    n_planned = len(json.loads((out / "plan.json").read_text())["quadruples"])
    assert s["n_combinations"] == 3 and s["n_valid_combinations"] == n_planned > 3
    assert f"{s['n_valid_combinations']} (3 validated" in printed
    assert s["n_success"] + s["n_fall"] + s["n_tilt"] + s["n_unstable"] == 3
    # auto: MuJoCo C without a GPU, and with one for a batch this small (--cpu-tail-worlds)
    assert s["backend"] == "mujoco"
