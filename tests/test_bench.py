"""The bench command runs on a CPU-only machine at a tiny size (timings are never asserted)."""

import json

import pytest
import shapes

pytest.importorskip("mujoco_warp")

from wiregrasp_batch.cli import main  # noqa: E402


def test_bench_tiny_on_cpu(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    out = tmp_path / "bench"
    code = main(["bench", "--parts", stl, "--sizes", "4", "8", "--nstep", "101",
                 "--mujoco-nstep", "20", "--lift-s", "0.3", "--e2e-combinations", "4",
                 "--backend", "cpu", "--out", str(out)])
    assert code == 0
    doc = json.load(open(out / "bench.json"))
    rows = doc["parts"][0]["throughput"]
    assert [r["nworld"] for r in rows] == [4, 8]
    for r in rows:
        assert r["warp_world_steps_per_s"] > 0 and r["mujoco_world_steps_per_s"] > 0
        assert r["ratio"] == pytest.approx(r["warp_world_steps_per_s"] /
                                           r["mujoco_world_steps_per_s"])
        assert not r["warp_overflow"]
        # device arrays per world: mujoco_warp Data of a 5-body scene is tens of kB
        assert 1e3 < r["array_bytes_per_world"] < 1e6
    e = doc["end_to_end"]
    assert e["n_combinations"] == 4 and e["sim_seconds"] == pytest.approx(0.3)
    assert {"simulate", "scene", "decompose"} <= set(e["stages_s"])
    # the decomposition both ways: CoACD's own time (recorded with the cache entry) and a load
    assert e["decompose_cold_s"] > 0 and e["decompose_cached_s"] >= 0
    k = doc["end_to_end_keep_failed"]  # the same grasps with failed worlds never parked
    assert e["retire_failed"] and not k["retire_failed"] and k["n_combinations"] == 4
    assert k["verdicts_equal_to_end_to_end"] == 1.0 and k["counts"] == e["counts"]
    c = doc["end_to_end_mujoco"]  # and on MuJoCo C, beside it
    assert c["backend"] == "mujoco" and c["n_combinations"] == 4
    assert 0.0 <= c["verdicts_equal_to_end_to_end"] <= 1.0
    md = (out / "bench.md").read_text()
    assert doc["cpu"] in md and "mujoco-warp" in md
    assert f"CoACD {e['decompose_cold_s']:.1f} s when the cache entry was made" in md
    assert "world-steps/s" in capsys.readouterr().out
