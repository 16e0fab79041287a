"""The diagnostic scripts: compare_runs.py on hand-made results, trace_grasp.py on a box."""

import csv
import importlib.util
import os

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location(
    "compare_runs", os.path.join(HERE, "..", "scripts", "compare_runs.py"))
compare_runs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compare_runs)


def write(run_dir, rows):
    os.makedirs(run_dir)
    with open(os.path.join(run_dir, "combinations.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, ["indices", "verdict", *compare_runs.METRICS])
        w.writeheader()
        for ind, verdict, tilt, slip in rows:
            w.writerow({"indices": ind, "verdict": verdict, "max_tilt_deg": tilt,
                        "max_slip_mm": slip, "max_penetration_mm": 0.06})


def test_agreement_flips_and_metric_moves(tmp_path):
    """Four shared combinations: one success stays (its tilt moves 0.5 degree), one success
    becomes a tilt, a fall stays; a combination only one run has is not counted."""
    write(tmp_path / "a", [("0 1 2 3", "success", 2.0, 1.0), ("0 1 2 4", "success", 3.0, 1.0),
                           ("0 1 2 5", "fall", 1.0, 9.0), ("0 1 2 6", "tilt", 12.0, 1.0),
                           ("0 1 2 7", "fall", 0.0, 9.0)])
    write(tmp_path / "b", [("0 1 2 3", "success", 2.5, 1.0), ("0 1 2 4", "tilt", 11.0, 1.0),
                           ("0 1 2 5", "fall", 1.0, 9.0), ("0 1 2 6", "tilt", 12.0, 1.0)])
    r = compare_runs.compare(compare_runs.load(tmp_path / "a"), compare_runs.load(tmp_path / "b"))
    assert r["n"] == 4 and r["verdicts_equal"] == 0.75
    assert r["success_flips"] == 1 and r["successes_in_both"] == 1
    assert abs(r["max_tilt_deg_abs_diff"]["max"] - 0.5) < 1e-9
    assert r["max_slip_mm_abs_diff"]["max"] == 0.0


def test_trace_grasp_prints_the_verdict_and_the_steps(tmp_path, capsys):
    """scripts/trace_grasp.py on a box: the verdict line, then one line per printed step with
    the part's rise against the hooks' (and their speed) and its contacts (the bed while it
    rests)."""
    import pytest

    pytest.importorskip("mujoco")
    from helpers import write_box

    spec = importlib.util.spec_from_file_location(
        "trace_grasp", os.path.join(HERE, "..", "scripts", "trace_grasp.py"))
    trace = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(trace)
    stl = write_box(tmp_path)
    trace.main([str(stl), "--indices", "0", "20", "40", "60", "--lift-s", "0.3", "--every",
                "100", "--", "--settle-s", "0.05"])
    lines = capsys.readouterr().out.splitlines()
    assert sum(ln.startswith("verdict ") for ln in lines) == 1
    steps = [ln for ln in lines if ln.startswith("t ")]
    assert len(steps) == 6  # 600 steps, every 100th
    assert "bed-" in steps[0] and "hooks   0.000 mm at 0.000 m/s" in steps[0]
    assert "hooks   5.000 mm at 0.100 m/s" in steps[1]  # t 0.1 s: rising, with their speed


def test_rim_lift_lifts_seeded_grasps_of_a_refined_rim(capsys):
    """scripts/rim_lift.py: two grasps of the 40-tooth rim (refined plan) lifted briefly; one
    JSON line with both verdicts."""
    import json
    import runpy

    import pytest

    pytest.importorskip("mujoco")
    mod = runpy.run_path(os.path.join(HERE, "..", "scripts", "rim_lift.py"), run_name="rim_lift")
    doc = mod["main"](["--grasps", "2", "--lift-s", "0.3"])
    assert doc["refined"]["n_fine"] > doc["refined"]["n_coarse"] == 81
    assert doc["grasps"] == 2 and sum(doc["counts"].values()) == 2
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == doc
