"""The bench command and its pieces on a CPU-only machine at tiny sizes (timings are never
asserted): bench.md from a made-up bench.json, one throughput row, a part's preparation, the
default part measured, and one small run of the command end to end."""

import json
import os

import pytest
from helpers import box_scene, run_cli, write_box

from wiregrasp_batch import bench

E2E = {"part": "box.stl", "n_combinations": 4, "sim_seconds": 0.3, "device": "cpu",
       "wall_s": 1.234, "plan_s": 0.5, "decompose_cold_s": 3.6, "decompose_cached_s": 0.002,
       "n_success": 1, "stages_s": {"decompose": 0.0, "scene": 0.1, "simulate": 1.0}}
DOC = {"cpu": "Test CPU", "cpu_cores": 2, "gpu": None,
       "versions": {"warp-lang": "1.0", "mujoco": "2.0", "mujoco-warp": "3.0",
                    "python": "3.11.0"},
       "timestep_s": 0.0005, "lift_s_default": 10.0, "lift_steps": 20000, "sizes": [16, 64],
       "parts": [{"part": "box.stl", "n_pieces": 1, "throughput": [
           {"nworld": 16, "warp_world_steps_per_s": 12345.0, "mujoco_world_steps_per_s": 2000.0,
            "ratio": 6.1725, "warp_combinations_per_s": 0.617, "mujoco_combinations_per_s": 0.1,
            "warp_capture_s": 0.25, "array_bytes_per_world": 40000.4,
            "device_bytes_per_world": 41000.0},
           {"nworld": 64, "mujoco_world_steps_per_s": 2500.0,  # a row without Warp
            "mujoco_combinations_per_s": 0.125}]}],
       "end_to_end": E2E,
       "end_to_end_mujoco": {**E2E, "device": "2 threads", "wall_s": 0.2, "n_success": 2,
                             "decompose_cold_s": None, "verdicts_equal_to_end_to_end": 0.75,
                             "stages_s": {"simulate": 0.2}},
       "planning": [{"part": "box.stl", "plan_s": 0.5, "quadruples_s": 0.125,
                     "n_quadruples": 26024, "combos_per_s": 1.23e6}]}


def test_markdown_of_a_made_up_bench_json():
    assert bench.to_markdown(DOC).splitlines() == [
        "CPU: Test CPU (2 cores); GPU: none; warp 1.0, mujoco 2.0, mujoco-warp 3.0, Python "
        "3.11.0; timestep 0.0005 s; combinations/s = world-steps/s / 20000 steps of a 10.0 s "
        "lift",
        "",
        "| part | pieces | nworld | Warp world-steps/s | MuJoCo C world-steps/s | ratio | Warp "
        "combinations/s | MuJoCo C combinations/s | capture s | array bytes/world (free-memory "
        "drop) |",
        "|---|---|---|---|---|---|---|---|---|---|",
        "| box.stl | 1 | 16 | 1.23e+04 | 2e+03 | 6.17 | 0.617 | 0.1 | 0.25 | 40000 (41000) |",
        "| box.stl | 1 | 64 | nan | 2.5e+03 | nan | nan | 0.125 | nan | - |",
        "",
        "End to end, box.stl, failed worlds parked (the default): 4 combinations x 0.3 s "
        "simulated on cpu: 1.23 s wall for the validation, decomposition cached (+ 0.50 s "
        "planning; CoACD 3.6 s when the cache entry was made, from the cache 0.002 s) "
        "(1 success); stages: decompose 0.00, scene 0.10, simulate 1.00",
        "",
        "End to end, box.stl, MuJoCo C, decided worlds dropped: 4 combinations x 0.3 s "
        "simulated on 2 threads: 0.20 s wall for the validation, decomposition cached (+ 0.50 s "
        "planning; CoACD not timed when the cache entry was made, from the cache 0.002 s) "
        "(2 successes; verdicts equal to the default run: 75.0 %); stages: simulate 0.20",
        "",
        "| part | plan s | quadruples s | quadruples | combos/s |",
        "|---|---|---|---|---|",
        "| box.stl | 0.500 | 0.125 | 26024 | 1.23e+06 |"]


def test_one_tiny_throughput_row_on_warp_cpu_and_mujoco_c():
    """Three worlds (the box's known grasps), a few steps: the row's rates agree with its
    times, the ratio with its rates, and each measurement reaches ``on_row``."""
    pytest.importorskip("mujoco_warp")
    poses, cfg, lift = box_scene("cpu")
    seen = []
    rows, t_compile = bench.sim_throughput(lift.mjm, lift.info, poses, cfg, [3], nstep=3,
                                           mujoco_nstep=2,
                                           on_row=seen.append)
    assert seen == rows and len(rows) == 1 and t_compile > 0
    r = rows[0]
    assert r["nworld"] == 3 and r["warp_device"] == "cpu" and r["mujoco_nworld"] == 3
    assert r["warp_world_steps_per_s"] == pytest.approx(3 * 2 / r["warp_step_s"])
    assert r["mujoco_world_steps_per_s"] == pytest.approx(3 * 2 / r["mujoco_s"])
    assert r["ratio"] == pytest.approx(r["warp_world_steps_per_s"] /
                                       r["mujoco_world_steps_per_s"])
    for k in ("warp", "mujoco"):  # whole lifts at the default length
        assert r[f"{k}_combinations_per_s"] == pytest.approx(
            r[f"{k}_world_steps_per_s"] / cfg.sim.nstep)
    assert not r["warp_overflow"] and r["device_bytes_per_world"] is None  # no GPU to ask
    # device arrays per world: mujoco_warp Data of a 5-body scene is tens of kB
    assert 1e3 < r["array_bytes_per_world"] < 1e6
    only_c, t_none = bench.sim_throughput(lift.mjm, lift.info, poses, cfg, [2], 3, 2,
                                          backends=("mujoco",))
    assert t_none is None and set(only_c[0]) == {"nworld", "mujoco_nworld", "mujoco_nstep",
                                                 "mujoco_s", "mujoco_world_steps_per_s",
                                                 "mujoco_combinations_per_s"}


def test_prepare_part_keeps_every_quadruple_and_times_the_cache(tmp_path):
    """Every valid quadruple, whatever the config's subset; the decomposition's CoACD time is
    the one recorded with its cache entry, and a second preparation loads that entry."""
    pytest.importorskip("mujoco")
    from wiregrasp_batch.params import Config, PlanParams, SimParams

    stl = write_box(tmp_path)
    config = Config(plan=PlanParams(bitmap_size_px=1000), sim=SimParams(max_combinations=3))
    prep, mjm, info, t = bench.prepare_part(stl, None, config)
    assert prep.n_grasps == prep.n_valid > 3 and info.npieces == len(prep.pieces)
    assert set(t) == {"plan", "decompose", "decompose_cached", "decompose_cold",
                      "decompose_from_cache", "scene"}
    assert t["decompose_cached"] == prep.decomposition_cached and t["decompose_cold"] > 0
    again, _, _, t2 = bench.prepare_part(stl, None, config)
    assert t2["decompose_cached"] and t2["decompose_cold"] == t["decompose_cold"]
    assert t2["decompose_from_cache"] == t2["decompose"]
    assert (again.indices == prep.indices).all()


def test_bench_without_parts_measures_the_default_part(tmp_path, capsys):
    """No --parts: bench plans and measures angle_block, shipped with the package
    (bench.default_part()), and prints bench.md, the file it wrote. One world, two steps."""
    pytest.importorskip("mujoco_warp")
    out = tmp_path / "b"
    code, printed, err = run_cli(capsys, "bench", "--out", out, "--sizes", "1", "--nstep", "2",
                                 "--mujoco-nstep", "1", "--e2e-combinations", "0",
                                 "--rule-combinations", "0", "--backend", "cpu")
    assert code == 0, err
    name = os.path.basename(bench.default_part())
    assert name == "trimesh__angle_block.STL"
    doc = json.load(open(out / "bench.json"))
    assert [p["part"] for p in doc["planning"]] == [p["part"] for p in doc["parts"]] == [name]
    entry = doc["parts"][0]
    assert entry["n_quadruples"] == doc["planning"][0]["n_quadruples"] > 0
    assert [r["nworld"] for r in entry["throughput"]] == [1]
    md = (out / "bench.md").read_text()
    assert f"| {name} | {entry['n_pieces']} | 1 | " in md
    assert printed.endswith(f"{md}\nwrote {os.path.join(out, 'bench.json')} and bench.md\n")


def test_bench_command_end_to_end_at_the_smallest_sizes(tmp_path, capsys):
    """The whole command at two tiny sizes, two steps and a 0.22 s lift on two grasps of a
    box (three for the rules rows): bench.json has every section, bench.md says what it
    measured."""
    pytest.importorskip("mujoco_warp")
    stl = write_box(tmp_path)
    out = tmp_path / "bench"
    code, printed, _ = run_cli(capsys, "bench", "--parts", stl, "--sizes", "2", "3", "--nstep",
                               "2", "--mujoco-nstep", "1", "--lift-s", "0.22",
                               "--e2e-combinations", "2", "--rule-combinations", "3",
                               "--backend", "cpu", "--out", out)
    assert code == 0
    doc = json.load(open(out / "bench.json"))
    assert set(doc) == {"cpu", "cpu_cores", "versions", "gpu", "timestep_s", "lift_s_default",
                        "lift_steps", "sizes", "planning", "parts", "end_to_end",
                        "end_to_end_mujoco", "end_to_end_keep_failed"}
    assert doc["gpu"] is None and doc["sizes"] == [2, 3]
    assert [p["part"] for p in doc["planning"]] == ["box.stl"]
    entry = doc["parts"][0]
    assert entry["part"] == "box.stl" and entry["n_pieces"] == 1
    assert entry["n_quadruples"] == doc["planning"][0]["n_quadruples"]
    rows = entry["throughput"]
    assert [r["nworld"] for r in rows] == [2, 3]
    for r in rows:
        assert r["warp_world_steps_per_s"] > 0 and r["mujoco_world_steps_per_s"] > 0
        assert r["ratio"] == pytest.approx(r["warp_world_steps_per_s"] /
                                           r["mujoco_world_steps_per_s"])
        assert not r["warp_overflow"]
        assert 1e3 < r["array_bytes_per_world"] < 1e6
    e = doc["end_to_end"]
    assert e["n_combinations"] == 2 and e["sim_seconds"] == pytest.approx(0.22)
    assert e["backend"] == "cpu" and e["retire_failed"]
    # the decomposition is timed apart (decompose_first_s), not as a stage of the validation
    assert {"simulate", "scene"} <= set(e["stages_s"]) and "decompose" not in e["stages_s"]
    # the decomposition both ways: CoACD's own time (recorded with the cache entry) and a load
    assert e["decompose_cold_s"] > 0 and e["decompose_cached_s"] >= 0
    k = doc["end_to_end_keep_failed"]  # the same grasps with failed worlds never parked
    assert not k["retire_failed"] and k["n_combinations"] == 2
    assert k["verdicts_equal_to_end_to_end"] == 1.0 and k["counts"] == e["counts"]
    c = doc["end_to_end_mujoco"]  # and on MuJoCo C, beside it: two level lifts of a box
    assert c["backend"] == "mujoco" and c["n_combinations"] == 2
    assert c["counts"] == e["counts"] == {"success": 2, "fall": 0, "tilt": 0, "unstable": 0}
    assert c["verdicts_equal_to_end_to_end"] == 1.0
    md = (out / "bench.md").read_text()
    # bench.md tells what bench.json holds: a row per size, a line per end-to-end run, the
    # rules rows and the planning row, each with bench.json's numbers
    assert md.startswith(f"CPU: {doc['cpu']} ({doc['cpu_cores']} cores); GPU: none; warp "
                         f"{doc['versions']['warp-lang']}, mujoco {doc['versions']['mujoco']}, "
                         f"mujoco-warp {doc['versions']['mujoco-warp']}, ")
    for r in rows:
        assert (f"| box.stl | 1 | {r['nworld']} | {r['warp_world_steps_per_s']:.3g} | "
                f"{r['mujoco_world_steps_per_s']:.3g} | {r['ratio']:.2f} | ") in md
    for key, how in (("end_to_end", "failed worlds parked (the default)"),
                     ("end_to_end_keep_failed", "every world simulated to the end"),
                     ("end_to_end_mujoco", "MuJoCo C, decided worlds dropped")):
        r = doc[key]
        assert (f"End to end, box.stl, {how}: 2 combinations x 0.22 s simulated on "
                f"{r['device']}: {r['wall_s']:.2f} s wall for the validation") in md, key
    for key, how in (("early", "early success rule (the default)"),
                     ("mujoco", "MuJoCo C, early success rule"), ("full_lift", "--full-lift")):
        r = entry["end_to_end_rules"][key]
        assert (f"| box.stl | {how} | {r['backend']} | 3 | 0.22 | {r['wall_s']:.2f} | "
                f"{r['grasps_per_s']:.3g} | 3 |") in md, key
    p = doc["planning"][0]
    assert (f"| box.stl | {p['plan_s']:.3f} | {p['quadruples_s']:.3f} | {p['n_quadruples']} "
            f"|") in md
    assert f"CoACD {e['decompose_cold_s']:.1f} s when the cache entry was made" in md
    assert "world-steps/s" in printed  # the progress lines, then bench.md
    assert printed.endswith(f"{md}\nwrote {os.path.join(out, 'bench.json')} and bench.md\n")
