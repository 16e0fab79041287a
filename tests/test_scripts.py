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

    trace = _script("trace_grasp")
    stl = write_box(tmp_path)
    trace.main([str(stl), "--indices", "0", "20", "40", "60", "--lift-s", "0.3", "--every",
                "100", "--", "--settle-s", "0.05", "--lift-ramp-s", "0.02"])
    lines = capsys.readouterr().out.splitlines()
    assert sum(ln.startswith("verdict ") for ln in lines) == 1
    steps = [ln for ln in lines if ln.startswith("t ")]
    assert len(steps) == 6  # 600 steps, every 100th
    assert "bed-" in steps[0] and "hooks   0.000 mm at 0.000 m/s" in steps[0]
    # t 0.1 s: rising at full speed (after 20 ms of speeding up), with their speed
    assert "hooks   4.000 mm at 0.100 m/s" in steps[1]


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


def _script(name):
    spec = importlib.util.spec_from_file_location(
        name, os.path.join(HERE, "..", "scripts", name + ".py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_model_check_compares_variants_of_the_same_grasps(tmp_path):
    """scripts/model_check.py on the box: two seeded grasps under the default and --full-lift;
    the same grasps in both, their verdicts compared, the tables written; a finished variant is
    not run again."""
    import json

    import pytest

    pytest.importorskip("mujoco")
    from helpers import write_box

    mc = _script("model_check")
    stl = write_box(tmp_path)
    out = tmp_path / "mc"
    args = ["--parts", str(stl), "--grasps", "2", "--lift-s", "0.3", "--out", str(out),
            "--variants", "default", "full-lift", "--pairs", "full-lift:default", "--",
            "--settle-s", "0.05"]
    mc.main(args)
    doc = json.loads((out / "model_check.json").read_text())
    part = doc["parts"]["box.stl"]
    assert part["grasps"] == 2 and sum(part["variants"]["default"]["counts"]) == 2
    fl = part["variants"]["full-lift"]
    # the box's grasps: the same verdicts whether or not a success is decided early
    assert fl["equal"] == 1.0 and fl["changed"] == [] and fl["early_successes_failing"] == 0
    assert part["pairs"]["full-lift:default"]["equal"] == 1.0
    assert fl["marginal"] == part["variants"]["default"]["marginal"] == 0.0
    md = (out / "model_check.md").read_text()
    assert "| box.stl |" in md and "full-lift:default equal" in md
    stamp = (out / "box.stl" / "default" / "results.json").stat().st_mtime_ns
    mc.main(args)
    assert (out / "box.stl" / "default" / "results.json").stat().st_mtime_ns == stamp


def test_contact_check_reports_a_quiet_box(capsys):
    """scripts/contact_check.py on the box (its own shape: one piece): at rest and carried by
    one grasp, no contact comes or goes and the part neither moves nor turns."""
    import pytest

    pytest.importorskip("mujoco")
    import tempfile

    from helpers import write_box

    cc = _script("contact_check")
    with tempfile.TemporaryDirectory() as d:
        from pathlib import Path

        stl = write_box(Path(d))
        doc = cc.main([str(stl), "--grasps", "1", "--rest-s", "0.4", "--lift-s", "0.4", "--",
                       "--settle-s", "0.05"])
    r = doc["parts"][0]
    assert r["rest"]["contact_changes"] == 0 and r["rest"]["moved_mm"] < 1e-3
    assert r["carry"][0]["contact_changes"] == 0 and r["carry"][0]["drift_mm"] < 0.01
    assert r["carry"][0]["rise_mm"] > 20
    assert "box.stl: rest moved" in capsys.readouterr().out


def test_model_cost_times_variants_side_by_side(tmp_path, monkeypatch):
    """scripts/model_cost.py on the box: the default scene and a variant taking turns, a few
    steps each (measured in this process here, not in a child of its own); rates per wall and
    CPU second and the ratio to the default."""
    import json

    import pytest

    pytest.importorskip("mujoco_warp")
    from helpers import write_box

    mc = _script("model_cost")
    stl = write_box(tmp_path)
    calls = []

    def in_process(root, part, a, run_args):
        calls.append(run_args)
        return mc.measure(part, a.sizes, a.nstep, a.mujoco_nstep, run_args)

    monkeypatch.setattr(mc, "run_worker", in_process)
    mc.main(["--part", str(stl), "--sizes", "2", "--nstep", "5", "--mujoco-nstep", "3",
             "--repeat", "2", "--variant", "soft=--solref-dampratio 0.3", "--json",
             str(tmp_path / "c.json")])
    assert calls == [[], ["--solref-dampratio", "0.3"]] * 2  # taking turns
    res = json.loads((tmp_path / "c.json").read_text())["results"]
    assert set(res) == {"default", "soft"}
    for r in res.values():
        assert r["nv"] == 11  # the free part, four hook slides, the powder's carrier
        assert len(r["all"]["warp_world_steps_per_s@2"]) == 2
        assert r["median"]["mujoco_world_steps_per_cpu_s@2"] > 0
    soft, default = res["soft"], res["default"]
    assert set(soft["ratio_to_default"]) == set(default["median"])
    for key, ratio in soft["ratio_to_default"].items():  # each rate against the default's
        assert ratio == pytest.approx(soft["median"][key] / default["median"][key]), key


def test_collider_check_tabulates_a_box(tmp_path, capsys):
    """scripts/collider_check.py on the box (its own one piece): at the bed and at every
    candidate point the pieces are the part before and after, nothing is done; the markdown
    row says so, the JSON holds the figures, and resting it does not move."""
    import json

    import pytest

    pytest.importorskip("mujoco")
    from helpers import write_box

    check = _script("collider_check")
    stl = write_box(tmp_path)
    out = tmp_path / "c.json"
    doc = check.main([str(stl), "--rest-s", "0.2", "--json", str(out), "--markdown",
                      str(tmp_path / "c.md"), "--", "--units", "mm"])
    (row,) = doc["rows"]
    assert row["bed"]["before"]["deviation_mm"] == row["bed"]["after"]["deviation_mm"] == 0.0
    assert row["points"]["before"]["n_failing"] == row["points"]["after"]["n_failing"] == 0
    assert row["pieces"] == {"before": 1, "after": 1} and row["method"] == "none needed"
    assert row["quadruples_inside"] == {"before": 0, "after": 0} and row["n_points"] > 0
    assert row["rest"]["after"]["moved_mm"] < 0.01 and row["rest"]["after"]["turned_deg"] < 0.01
    assert json.loads(out.read_text())["rows"] == doc["rows"]
    table = (tmp_path / "c.md").read_text().splitlines()
    assert len(table) == 3 and table[2].startswith("| box.stl | as-is |")
    assert "1 -> 1" in table[2] and "none" not in capsys.readouterr().err


def test_marginal_bands_counts_the_flips_each_band_holds(tmp_path):
    """scripts/marginal_bands.py on two hand-made runs of three grasps: one flips between a
    success at 9.6 degrees and a tilt that crept over the threshold at 3 degrees/s (held), one
    between a success at 2 degrees and a tilt toppling at 400 degrees/s (held by no band of the
    grid), one agrees."""
    import json

    mb = _script("marginal_bands")

    def combo(i, verdict, tilt, spin=None):
        return {"indices": [i, i + 1, i + 2, i + 3], "verdict": verdict, "max_tilt_deg": tilt,
                "max_slip_mm": 0.1, "fail_spin_deg_s": spin, "fail_drop_mm_s": None,
                "picked_up": True}

    sim = {"tilt_threshold_deg": 10.0, "fall_threshold_mm": 5.0}
    runs = {"default": [combo(0, "success", 9.6), combo(4, "success", 2.0),
                        combo(8, "success", 1.0)],
            "warp-cpu": [combo(0, "tilt", 10.01, 3.0), combo(4, "tilt", 10.2, 400.0),
                         combo(8, "success", 1.0)]}
    for name, combos in runs.items():
        (tmp_path / "part.stl" / name).mkdir(parents=True)
        (tmp_path / "part.stl" / name / "results.json").write_text(
            json.dumps({"params": {"sim": sim}, "combinations": combos}))
    mb.main([str(tmp_path), "--json", str(tmp_path / "b.json")])
    rows = json.loads((tmp_path / "b.json").read_text())["rows"]

    def row(tilt, spin):
        return next(r for r in rows if r["tilt_deg"] == tilt and r["spin_deg_s"] == spin
                    and r["slip_mm"] == 0.5 and r["drop_mm_s"] == 5.0)

    assert all(r["grasps"] == 3 and r["flips"] == 2 for r in rows)
    # the slow tilt (3 deg/s) is a marginal failure at every spin band of the grid
    assert all(row(t, w)["flips_held"] == 1 and row(t, w)["flagged"] == 1
               for t in (0.5, 1.0, 3.0) for w in (5.0, 60.0))
    # the toppling flip is never held: it stays among the unflagged, which agree on half
    assert row(3.0, 5.0)["equal_not_marginal"] == 0.5
