"""Progress: the library reports stages to a callback; the CLI draws them on a terminal only."""

import io
import os

import numpy as np
import pytest
import shapes

from wiregrasp_batch.cli import main
from wiregrasp_batch.display import ProgressDisplay
from wiregrasp_batch.params import Config, PlanParams, SimParams
from wiregrasp_batch.pipeline import prepare, validate
from wiregrasp_batch.progress import ProgressEvent

SHORT = dict(lift_s=0.3, settle_s=0.05, max_combinations=3)


def _events(tmp_path, backend):
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    cfg = Config(plan=PlanParams(units="mm"), sim=SimParams(backend=backend, **SHORT))
    seen = []
    prep = prepare(stl, cfg, progress=seen.append)
    v = validate(prep, cfg, progress=seen.append)
    return seen, v


def _check_stages(seen, n):
    assert all(isinstance(e, ProgressEvent) for e in seen)
    stages = [e.stage for e in seen]
    # decomposition, then the compile, then the validation, each once, in that order
    first = {s: stages.index(s) for s in ("decompose", "compile", "validate")}
    last = {s: len(stages) - 1 - stages[::-1].index(s) for s in first}
    assert last["decompose"] < first["compile"] and last["compile"] < first["validate"]
    assert [(e.done, e.total) for e in seen if e.stage == "decompose"] == [(0, 1), (1, 1)]
    assert [(e.done, e.total) for e in seen if e.stage == "compile"] == [(0, 1), (1, 1)]
    val = [e for e in seen if e.stage == "validate"]
    assert all(e.total == n and 0 <= e.done <= n for e in val)
    assert np.all(np.diff([e.fraction for e in val]) >= 0)
    assert (val[-1].done, val[-1].fraction) == (n, 1.0)


def test_the_callback_sees_every_stage_mujoco_c(tmp_path):
    pytest.importorskip("mujoco")
    seen, v = _events(tmp_path, "mujoco")
    _check_stages(seen, 3)
    # 0.3 s is 600 steps: the rollout's time chunks report in between
    assert len([e for e in seen if e.stage == "validate"]) >= 3


def test_the_callback_sees_every_stage_warp_cpu(tmp_path):
    pytest.importorskip("warp")
    pytest.importorskip("mujoco_warp")
    seen, v = _events(tmp_path, "cpu")
    _check_stages(seen, 3)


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
               ProgressEvent("validate", 8, 8, 1.0)]:
        display(ev)
    display.close()


def test_the_display_draws_on_a_terminal_only_and_not_when_quiet():
    term = _Terminal()
    _feed(ProgressDisplay(stream=term))
    text = term.getvalue()
    for what in ("convex decomposition (CoACD)", "compiling the model", "validating",
                 "3/8 decided", "8/8 decided", "100%"):
        assert what in text
    for quiet, stream in ((True, _Terminal()), (False, io.StringIO())):
        _feed(ProgressDisplay(quiet=quiet, stream=stream))
        assert stream.getvalue() == ""


def test_run_has_quiet():
    from wiregrasp_batch.cli import build_parser

    a = build_parser().parse_args(["run", "x.stl", "--out", "o", "--quiet"])
    assert a.quiet and os.path.basename(a.part) == "x.stl"
