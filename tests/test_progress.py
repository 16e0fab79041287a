"""Progress: the library reports stages to a callback; the CLI draws them on a terminal only."""

import io
import sys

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
    dec = [e for e in seen if e.stage == "decompose"]
    assert [(e.done, e.total) for e in dec] == [(0, 1)] * (len(dec) - 1) + [(1, 1)]
    assert all(e.label for e in dec[1:])  # what it is doing, then how many pieces it gave
    assert dec[-1].label.endswith(" pieces") or dec[-1].label.endswith("from the cache")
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
    """The events of a run, as the library sends them: each stepping stage's end reported
    twice (by its last batch, then as done)."""
    for ev in [ProgressEvent("decompose", 0, 1),
               ProgressEvent("decompose", 0, 1, label="round 2: splitting 4 pieces"),
               ProgressEvent("decompose", 1, 1, label="32 pieces"),
               ProgressEvent("compile", 0, 1), ProgressEvent("compile", 1, 1),
               ProgressEvent("validate", 0, 8, 0.0), ProgressEvent("validate", 3, 8, 0.5),
               ProgressEvent("validate", 8, 8, 1.0), ProgressEvent("validate", 8, 8, 1.0),
               ProgressEvent("trials", 0, 64, 0.0, "round 1"),
               ProgressEvent("trials", 64, 64, 1.0, "round 1"),
               ProgressEvent("trials", 64, 64, 1.0, "round 1"),
               ProgressEvent("trials", 5, 54, 0.2, "round 2"),
               ProgressEvent("trials", 54, 54, 1.0, "round 2"),
               ProgressEvent("trials", 54, 54, 1.0, "round 2")]:
        display(ev)
    display.close()


def screen(text: str) -> list:
    """The lines a terminal shows after ``text`` (carriage returns overwrite the line, cursor
    ups go back a line, erase-to-end clears)."""
    import re

    lines, row, col = [""], 0, 0
    for tok in re.split(r"(\x1b\[\d*[A-Za-z]|\r|\n)", text):
        if tok == "\n":
            row, col = row + 1, 0
            lines += [""] * (row + 1 - len(lines))
        elif tok == "\r":
            col = 0
        elif tok.startswith("\x1b["):
            n = int(tok[2:-1] or 1)
            if tok.endswith("A"):
                row = max(0, row - n)
            elif tok.endswith("K"):
                lines[row] = lines[row][:col]
        else:
            line = lines[row].ljust(col)
            lines[row] = line[:col] + tok + line[col + len(tok):]
            col += len(tok)
    return [ln.rstrip() for ln in lines if ln.strip()]


def test_the_display_leaves_one_line_per_stage():
    """Decomposition, compile, validation and the ranking (both rounds in one bar) end as one
    line each, whatever reports a stage's end again; the ranking's line counts every round's
    trials."""
    term = _Terminal()
    _feed(ProgressDisplay(stream=term))
    shown = screen(term.getvalue())
    assert len(shown) == 4, shown
    decompose, compile_, validate_, trials = shown
    assert decompose.startswith("convex decomposition (CoACD): 00:0")
    assert decompose.endswith("32 pieces")
    assert compile_.startswith("compiling the kernels")
    assert validate_.startswith("validating: 100%") and "8/8 grasps decided" in validate_
    assert trials.startswith("ranking: trials (round 2): 100%")
    assert "118/118 trials decided" in trials


def test_coacd_s_search_is_told_in_words():
    """CoACD's info log, round by round: the pool it splits, the share started (its threads
    report out of order: the largest counts)."""
    from wiregrasp_batch.physics.decompose import search_progress

    state = {}
    log = ["[2026-12-22 10:18:13.717] [CoACD] [info] # Points: 352",
           "[2026-12-22 10:18:19.575] [CoACD] [info] iter 3 ---- waiting pool: 8",
           "[2026-12-22 10:18:19.576] [CoACD] [info] Processing [50.0%]",
           "[2026-12-22 10:18:19.580] [CoACD] [info] Processing [0.0%]"]
    said = [search_progress(line, state) for line in log]
    assert said == [None, "round 4: splitting 8 pieces",
                    "round 4: splitting 8 pieces, 50 % started",
                    "round 4: splitting 8 pieces, 50 % started"]


def test_the_decomposition_child_s_log_comes_back_as_it_runs():
    """The child's stderr is read as it comes: CoACD's info lines become progress, in order,
    its other lines stay for the error message, and its stdout is the result (a child that
    prints as CoACD does and echoes its stdin)."""
    import sys

    from wiregrasp_batch.physics.decompose import _run_child

    child = ("import sys\n"
             "sys.stderr.write('[t] [CoACD] [info] iter 0 ---- waiting pool: 1\\n')\n"
             "sys.stderr.write('[t] [CoACD] [info] Processing [100.0%]\\n')\n"
             "sys.stderr.write('something else\\n')\n"
             "sys.stdout.buffer.write(sys.stdin.buffer.read()[::-1])\n")
    said = []
    code, out, other = _run_child([sys.executable, "-c", child], b"pieces", 60.0, said.append)
    assert (code, out, other) == (0, b"seceip", ["something else"])
    assert said == ["round 1: splitting 1 pieces", "round 1: splitting 1 pieces, 100 % started"]
    assert _run_child([sys.executable, "-c", "import time; time.sleep(30)"], b"", 0.5,
                      None) is None  # past its time: killed


def test_a_cpu_run_prints_no_cuda_warning():
    """Without a CUDA driver, starting Warp (for --backend cpu) prints nothing about it."""
    import subprocess
    import sys

    pytest.importorskip("warp")
    from wiregrasp_batch.physics.backends import cuda_driver_present

    if cuda_driver_present():
        pytest.skip("a CUDA driver is present here: Warp has nothing to warn about")
    r = subprocess.run([sys.executable, "-c", "import warp\n"
                        "from wiregrasp_batch.physics.backends import start_warp\n"
                        "start_warp(); print(warp.is_cuda_available())"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr
    assert "CUDA driver" not in r.stderr


def test_the_display_draws_on_a_terminal_only_and_not_when_quiet():
    term = _Terminal()
    _feed(ProgressDisplay(stream=term))
    text = term.getvalue()
    for what in ("convex decomposition (CoACD)", "compiling the kernels", "validating",
                 "3/8 grasps decided", "8/8 grasps decided", "100%",
                 "ranking: trials (round 1)", "64/64 trials decided",
                 "ranking: trials (round 2)", "69/118 trials decided"):
        assert what in text
    for quiet, stream in ((True, _Terminal()), (False, io.StringIO())):
        _feed(ProgressDisplay(quiet=quiet, stream=stream))
        assert stream.getvalue() == ""


@pytest.mark.parametrize("quiet", [False, True])
def test_run_draws_its_progress_on_a_terminal_unless_quiet(tmp_path, monkeypatch, quiet):
    """``run`` with stderr a terminal draws its stages there (the decomposition, the lifts);
    with ``--quiet`` nothing but what it has to say."""
    from helpers import SHORT_ARGS, write_box

    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    code = main(["run", write_box(tmp_path), "--out", str(tmp_path / "o"), "--units", "mm",
                 "--backend", "mujoco", "--max-combinations", "2", "--trials", "0",
                 *SHORT_ARGS, *(["--quiet"] if quiet else [])])
    assert code in (0, 3)
    drawn = term.getvalue()
    for what in ("convex decomposition (CoACD)", "validating", "2/2 grasps decided"):
        assert (what in drawn) != quiet, what
