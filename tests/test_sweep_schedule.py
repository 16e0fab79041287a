"""A sweep's scheduling: workers prepare the next parts while the driver validates, the driver
takes them in the order they became ready, a part whose decomposition fails is its error row,
a sweep killed with parts prepared ahead resumes without losing a finished one, and the rate
it reports (OUT/sweep.json, the summary's last line)."""

import contextlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
import shapes
from test_sweep import FAST

from wiregrasp_batch.sweep import pool
from wiregrasp_batch.sweep.jobs import Job

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def wait_for(what, timeout_s: float = 120.0, poll_s: float = 0.02):
    """Wait until ``what()`` is true (fails after ``timeout_s``); returns its value."""
    deadline = time.monotonic() + timeout_s
    while not (got := what()):
        assert time.monotonic() < deadline, f"still waiting for {what.__doc__ or what}"
        time.sleep(poll_s)
    return got


def gated_task(name: str, folder: str):
    """A worker's job in the pool test: job 'first' waits until the driver has taken another
    answer (the file 'gate'), every job marks that it ran. Returns (its name, the worker's
    niceness)."""
    if name == "first":
        wait_for(lambda: os.path.exists(os.path.join(folder, "gate")))
    open(os.path.join(folder, name + ".ran"), "w").close()
    return name, os.nice(0)


def test_workers_go_on_while_the_driver_uses_an_answer_taken_in_order_of_readiness(tmp_path):
    """While the driver holds the first answer it takes, the two workers go on with every
    job left (up to ``workers + ahead`` in flight or waiting); the first job submitted, held
    back, is answered after the others that were ready before it. The workers run at the
    priority asked for (the one a GPU's driver gives them)."""
    names = ["first", "a", "b", "c", "d", "e"]
    jobs = [Job(n, n, "") for n in names]
    taken = []
    nice = min(19, os.nice(0) + pool.WORKER_NICE)

    def on_result(job, answer):
        assert answer == (job.path, nice)
        answer = answer[0]
        if not taken:  # the first answer taken: every other job runs meanwhile
            def others_ran():
                return all((tmp_path / f"{n}.ran").exists() for n in names[2:])
            wait_for(others_ran)
            (tmp_path / "gate").touch()
        taken.append(answer)
        return []

    pool.run_local(jobs, lambda job: (gated_task, (job.path, str(tmp_path))), on_result,
                   lambda job: pytest.fail(f"{job.path} lost"), workers=2, ahead=4,
                   nice=pool.WORKER_NICE)
    assert sorted(taken) == sorted(names) and taken[-1] == "first"
    assert taken[0] != "first"


def timed_task(name: str):
    """A worker's job in the one-after-another test: (its name, when it started, when it
    ended), on the clock every process shares (CLOCK_MONOTONIC)."""
    t0 = time.monotonic()
    return name, t0, time.monotonic()


def test_ahead_zero_prepares_no_part_while_one_is_used(tmp_path):
    """``ahead=0`` with one worker: each job starts only after the driver is done with the
    last answer (the sweep's one-after-another baseline), every job answered once, in order."""
    spans = []

    def on_result(job, answer):
        name, started, ended = answer
        t_in = time.monotonic()
        while time.monotonic() < t_in + 0.2:  # long enough for a worker to start the next job
            pass
        spans.append((name, started, ended, t_in, time.monotonic()))
        return []

    names = ["a", "b", "c"]
    pool.run_local([Job(n, n, "") for n in names], lambda job: (timed_task, (job.path,)),
                   on_result, lambda job: pytest.fail(f"{job.path} lost"), workers=1, ahead=0)
    assert [s[0] for s in spans] == names
    for before, after in zip(spans, spans[1:], strict=False):
        assert after[1] >= before[4]  # started once the last answer was used


DECOMPOSITION_FAILS = '''
import os

from wiregrasp_batch import pipeline
from wiregrasp_batch.physics.decompose import DecompositionError
from wiregrasp_batch.sweep.tasks import prepare_part


def prepare(path, *args):
    """box1's decomposition fails as CoACD's would (the worker lives on: it prepares the
    next parts with the real one). Each part's worker notes its niceness (PATH.nice)."""
    with open(path + ".nice", "w") as f:
        f.write(str(os.nice(0)))
    if "box1" not in path:
        return prepare_part(path, *args)
    real = pipeline.decompose_part

    def fail(*a, **k):
        raise DecompositionError("CoACD convex decomposition failed: exit status -6")

    pipeline.decompose_part = fail
    try:
        return prepare_part(path, *args)
    finally:
        pipeline.decompose_part = real
'''


def test_parts_are_prepared_ahead_of_the_validation_and_a_failed_decomposition_is_its_row(
        tmp_path, monkeypatch, capsys):
    """The first part the driver validates waits (in its validation) until every other part
    has been planned (its plan.json written) by the two workers: they went on while it
    validated. box1's decomposition fails: its error row, the others are done; the run's
    rate is in OUT/sweep.json and the summary's last line."""
    from wiregrasp_batch.params import Config, SimParams, TrialParams
    from wiregrasp_batch.sweep import driver, tasks

    (tmp_path / "mod").mkdir()
    (tmp_path / "mod" / "failing_decomposition.py").write_text(DECOMPOSITION_FAILS)
    monkeypatch.syspath_prepend(str(tmp_path / "mod"))  # spawn passes sys.path on
    import failing_decomposition

    monkeypatch.setattr(tasks, "prepare_part", failing_decomposition.prepare)
    (tmp_path / "in").mkdir()
    for k in range(4):
        shapes.write_binary_stl(tmp_path / "in" / f"box{k}.stl", shapes.square(30.0 + 4 * k, 8.0))
    out = tmp_path / "out"
    real_finish, seen = tasks.finish_part, []

    def finish_after_the_others_are_planned(job, ready, *args):
        if not seen:
            def planned():
                return len(list(out.glob("parts/*/plan.json"))) == 4
            wait_for(planned)
        seen.append(os.path.basename(job.path))
        return real_finish(job, ready, *args)

    monkeypatch.setattr(tasks, "finish_part", finish_after_the_others_are_planned)
    config = Config(sim=SimParams(backend="mujoco", lift_s=0.3, settle_s=0.05,
                                  max_combinations=4), trials=TrialParams(trials=2, race=False))
    res = driver.run_sweep([str(tmp_path / "in")], str(out), config,
                           cache_dir=str(tmp_path / "cache"), workers=2)
    got = {os.path.basename(r.path): (r.status, r.error) for r in res.rows}
    assert got.pop("box1.stl") == ("error", "DecompositionError: CoACD convex decomposition "
                                            "failed: exit status -6")
    assert got == {f"box{k}.stl": ("done", None) for k in (0, 2, 3)}
    assert sorted(seen) == [f"box{k}.stl" for k in range(4)]
    nice = str(min(19, os.nice(0) + pool.WORKER_NICE))  # below the validation, MuJoCo C's
    assert [(tmp_path / "in" / f"box{k}.stl.nice").read_text() for k in range(4)] == [nice] * 4

    rate = json.loads((out / "sweep.json").read_text())
    assert rate == res.rate and rate["finished_at"] is not None
    assert (rate["parts_done"], rate["parts_failed"], rate["workers"], rate["ahead"]) == (
        3, 1, 2, 2)
    summaries = [json.loads(r.summary_json) for r in res.rows if r.status == "done"]
    assert rate["grasps"] == 12 and rate["trial_lifts"] == sum(
        s["ranking"]["n_trials"] for s in summaries) > 0
    assert rate["grasps_per_s"] > 0 and rate["parts_per_hour"] > 0
    assert 0 < rate["validating_share"] <= rate["busy_share"] <= 1
    assert rate["backends"] == ["mujoco"] and rate["parts_decomposed"] == 3  # a cold cache
    line = res.lines(str(out / "results.sqlite"))[-1]
    assert line.startswith("rate: 3 parts done in ") and " grasps/s " in line


def test_the_rate_file_follows_its_schema_and_the_report_shows_it(tmp_path, capsys):
    import jsonschema

    from wiregrasp_batch.cli import main

    (tmp_path / "in").mkdir()
    shapes.write_binary_stl(tmp_path / "in" / "box.stl", shapes.square(30.0, 8.0))
    out = tmp_path / "out"
    assert main(["sweep", str(tmp_path / "in"), "--out", str(out), *FAST, "--ahead", "0",
                 "--cache-dir", str(tmp_path / "cache")]) == 0
    said = capsys.readouterr().out.splitlines()
    assert said[-1].startswith("rate: 1 part done in ")
    assert said[-1].endswith("; 1 worker preparing, 1 part decomposed (not from the cache)")
    with open(os.path.join(ROOT, "docs", "schema", "sweep.schema.json")) as f:
        schema = json.load(f)
    doc = json.loads((out / "sweep.json").read_text())
    jsonschema.validate(doc, schema)
    assert (doc["workers"], doc["ahead"]) == (1, 0)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**doc, "busy_share": -1}, schema)
    assert main(["report", str(out)]) == 0
    page = (out / "report" / "index.html").read_text()
    assert "parts/h" in page and f"{doc['parts_per_hour']:,.0f} parts/h" in page
    # a hostile sweep.json: a link to elsewhere, or nonsense, is no figure on the page
    (out / "sweep.json").unlink()
    (out / "sweep.json").symlink_to(tmp_path / "in" / "box.stl")
    assert main(["report", str(out)]) == 0
    assert "parts/h" not in (out / "report" / "index.html").read_text()
    (out / "sweep.json").unlink()
    (out / "sweep.json").write_text('{"parts_done": "<script>", "wall_seconds": -3}')
    assert main(["report", str(out)]) == 0
    assert "parts/h" not in (out / "report" / "index.html").read_text()
    capsys.readouterr()


def _rows(db, sql):
    with contextlib.closing(sqlite3.connect(db)) as c:
        return c.execute(sql).fetchall()


HELD = '''
"""The sweep's CLI with its validations held: the first until every part is planned (the
workers went on ahead of it), the second until the process is killed."""
import glob
import os
import sys
import time

from wiregrasp_batch.cli import main
from wiregrasp_batch.sweep import tasks

real, seen = tasks.finish_part, []


def held(job, ready, *args):
    seen.append(job)
    out = os.path.dirname(os.path.dirname(job.out_dir))  # OUT/parts/<name>
    while len(seen) == 2 or len(glob.glob(os.path.join(out, "parts", "*", "plan.json"))) < 4:
        time.sleep(0.02)
    return real(job, ready, *args)


if __name__ == "__main__":
    tasks.finish_part = held
    sys.exit(main(sys.argv[1:]))
'''


def test_a_sweep_killed_with_parts_prepared_ahead_resumes_losing_no_finished_part(tmp_path,
                                                                                   capsys):
    """SIGKILL once a part is stored and the three others are prepared ahead (planned, not
    stored; the second held in its validation): the rerun keeps the stored part as it was and
    computes the others."""
    (tmp_path / "in").mkdir()
    for k in range(4):
        shapes.write_binary_stl(tmp_path / "in" / f"box{k}.stl", shapes.square(30.0 + 4 * k, 8.0))
    out = tmp_path / "out"
    db = out / "results.sqlite"
    (tmp_path / "held.py").write_text(HELD)
    args = ["sweep", str(tmp_path / "in"), "--out", str(out),
            *[a for a in FAST if a not in ("--workers", "1")], "--workers", "2"]
    proc = subprocess.Popen([sys.executable, str(tmp_path / "held.py"), *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        def stored_and_ahead():
            """a part stored, the three others planned and not stored"""
            with contextlib.suppress(sqlite3.Error):
                if db.exists():
                    n = _rows(db, "SELECT COUNT(*) FROM parts")[0][0]
                    return n == 1 and len(list(out.glob("parts/*/plan.json"))) == 4
            return False

        wait_for(stored_and_ahead, timeout_s=300)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    kept = _rows(db, "SELECT sha256, finished_at FROM parts WHERE status='done'")
    assert len(kept) == 1
    assert _rows(db, "SELECT COUNT(*) FROM combinations")[0][0] == 4
    rate = json.loads((out / "sweep.json").read_text())  # the killed run's, as of its last part
    assert (rate["parts_done"], rate["finished_at"]) == (1, None)
    from wiregrasp_batch.cli import main

    assert main(args) == 0  # the same sweep again, here
    capsys.readouterr()
    final = _rows(db, "SELECT sha256, finished_at FROM parts WHERE status='done'")
    assert len(final) == 4 and set(kept) <= set(final)
    assert _rows(db, "SELECT COUNT(*) FROM combinations")[0][0] == 16
    rate = json.loads((out / "sweep.json").read_text())  # the rerun's own figures
    assert (rate["parts_done"], rate["parts_skipped"]) == (4 - len(kept), len(kept))
