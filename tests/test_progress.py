"""Progress: the library reports stages to a callback; the CLI draws them on a terminal only."""

import io
import os

import numpy as np
import pytest
import shapes

from wiregrasp_batch.cli import main
from wiregrasp_batch.display import ProgressDisplay
from wiregrasp_batch.params import Config, PlanParams, SimParams
from wiregrasp_batch.pipeline import prepare, rank, validate
from wiregrasp_batch.progress import ProgressEvent

SHORT = dict(lift_s=0.3, settle_s=0.05, lift_ramp_s=0.02, max_combinations=3)


def _events(tmp_path, backend, ranked=False):
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    cfg = Config(plan=PlanParams(units="mm"), sim=SimParams(backend=backend, **SHORT))
    seen = []
    prep = prepare(stl, cfg, progress=seen.append)
    v = validate(prep, cfg, progress=seen.append)
    rk = rank(prep, v, cfg, progress=seen.append) if ranked else None
    return seen, v, rk


def _check_stages(seen, n, compiles: bool):
    """Decomposition, then (on Warp only) the kernels' compile, then the validation, each once,
    in that order."""
    assert all(isinstance(e, ProgressEvent) for e in seen)
    stages = [e.stage for e in seen]
    names = ("decompose", "compile", "validate") if compiles else ("decompose", "validate")
    first = {s: stages.index(s) for s in names}
    last = {s: len(stages) - 1 - stages[::-1].index(s) for s in first}
    for a, b in zip(names[:-1], names[1:], strict=True):
        assert last[a] < first[b]
    assert [(e.done, e.total) for e in seen if e.stage == "decompose"] == [(0, 1), (1, 1)]
    compile_events = [(e.done, e.total) for e in seen if e.stage == "compile"]
    assert compile_events == ([(0, 1), (1, 1)] if compiles else [])
    val = [e for e in seen if e.stage == "validate"]
    assert all(e.total == n and 0 <= e.done <= n for e in val)
    assert np.all(np.diff([e.fraction for e in val]) >= 0)
    assert (val[-1].done, val[-1].fraction) == (n, 1.0)


def test_the_callback_sees_every_stage_mujoco_c(tmp_path):
    """MuJoCo C compiles nothing: no compile stage. The ranking's rounds report their trials
    (counted as trials) under 'trials', labelled with the round."""
    pytest.importorskip("mujoco")
    seen, v, rk = _events(tmp_path, "mujoco", ranked=True)
    _check_stages(seen, 3, compiles=False)
    # 0.3 s is 600 steps: the rollout's time chunks report in between
    assert len([e for e in seen if e.stage == "validate"]) >= 3
    trials = [e for e in seen if e.stage == "trials"]
    assert len(rk.rounds) >= 2
    for k, r in enumerate(rk.rounds, 1):
        mine = [e for e in trials if e.label == f"round {k}"]
        n = len(r.rows) * r.count
        assert mine and all(e.total == n for e in mine)
        assert (mine[-1].done, mine[-1].fraction) == (n, 1.0)
    assert len(trials) == sum(e.label.startswith("round ") for e in trials)


def test_the_callback_sees_every_stage_warp_cpu(tmp_path):
    pytest.importorskip("warp")
    pytest.importorskip("mujoco_warp")
    seen, v, _ = _events(tmp_path, "cpu")
    _check_stages(seen, 3, compiles=True)


def test_a_run_without_a_terminal_prints_no_progress(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    code = main(["run", stl, "--out", str(tmp_path / "o"), "--backend", "mujoco",
                 "--lift-s", "0.3", "--settle-s", "0.05", "--max-combinations", "2"])
    out, err = capsys.readouterr()
    assert code == 0 and err == ""
    assert "\r" not in out and "number of success combinations" in out


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _feed(display):
    for ev in [ProgressEvent("decompose", 0, 1), ProgressEvent("decompose", 1, 1),
               ProgressEvent("compile", 0, 1), ProgressEvent("compile", 1, 1),
               ProgressEvent("validate", 0, 8, 0.0), ProgressEvent("validate", 3, 8, 0.5),
               ProgressEvent("validate", 8, 8, 1.0),
               ProgressEvent("trials", 0, 64, 0.0, "round 1"),
               ProgressEvent("trials", 64, 64, 1.0, "round 1"),
               ProgressEvent("trials", 5, 54, 0.2, "round 2"),
               ProgressEvent("trials", 54, 54, 1.0, "round 2")]:
        display(ev)
    display.close()


def test_the_display_draws_on_a_terminal_only_and_not_when_quiet():
    term = _Terminal()
    _feed(ProgressDisplay(stream=term))
    text = term.getvalue()
    for what in ("convex decomposition (CoACD)", "compiling the kernels", "validating",
                 "3/8 grasps decided", "8/8 grasps decided", "100%",
                 "ranking: trials (round 1)", "64/64 trials decided",
                 "ranking: trials (round 2)", "5/54 trials decided"):
        assert what in text
    for quiet, stream in ((True, _Terminal()), (False, io.StringIO())):
        _feed(ProgressDisplay(quiet=quiet, stream=stream))
        assert stream.getvalue() == ""


def test_run_has_quiet():
    from wiregrasp_batch.cli import build_parser

    a = build_parser().parse_args(["run", "x.stl", "--out", "o", "--quiet"])
    assert a.quiet and os.path.basename(a.part) == "x.stl"
