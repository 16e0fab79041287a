"""Hostile folders, unlucky processes: what the tools read and write, and how they die.

Child processes run with a tight address-space limit (RLIMIT_AS) where a regression would
otherwise eat the machine's memory, and with a timeout where it would hang.
"""

import contextlib
import json
import os
import resource
import signal
import socket
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest
import shapes
from helpers import run_cli as run_main

from wiregrasp_batch.cli import main

# no ranking (--trials 0): what these tests check is the sweep, not the trials
FAST = ["--backend", "mujoco", "--lift-s", "0.3", "--settle-s", "0.05", "--lift-ramp-s", "0.02",
        "--max-combinations", "4", "--trials", "0", "--workers", "1", "--quiet"]
RUN = FAST[:-3]  # run and validate take no --workers, --quiet
GIB = 1 << 30


def _limit_memory(nbytes):
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (nbytes, nbytes))
    return limit


def _group_members(pgid: int) -> list:
    """Live (not zombie) processes of process group ``pgid``."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] not in "ZX":
            out.append(int(d))
    return out


def _wait_group_gone(pgid: int, timeout_s: float = 20.0) -> list:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        left = _group_members(pgid)
        if not left:
            return []
        time.sleep(0.2)
    return _group_members(pgid)


def _kill_group(pgid: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGKILL)


def cli(*args, memory=2 * GIB, timeout=180):
    """The CLI in its own process group, under an address-space limit; (rc, stdout, stderr).
    Whatever it leaves behind is killed."""
    cmd = [sys.executable, "-m", "wiregrasp_batch", *map(os.fsencode, args)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, preexec_fn=_limit_memory(memory))
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _kill_group(proc.pid)
        proc.communicate()
        pytest.fail(f"{' '.join(map(str, args[:2]))} still running after {timeout} s")
    finally:
        _kill_group(proc.pid)
    return proc.returncode, out.decode(errors="backslashreplace"), err.decode(
        errors="backslashreplace")


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err and "Warning" not in err
    return lines[0]


def box(path, side=30.0):
    return shapes.write_binary_stl(path, shapes.square(side, 8.0))


def rows(db, sql):
    with sqlite3.connect(db) as c:
        c.text_factory = lambda b: b.decode("utf-8", "backslashreplace")
        return c.execute(sql).fetchall()


# -- reading only regular files, with a size cap -------------------------------------------


def test_fifo_and_dev_zero_are_refused_before_reading(tmp_path):
    fifo = tmp_path / "pipe.stl"
    os.mkfifo(fifo)
    zero = tmp_path / "zero.stl"
    zero.symlink_to("/dev/zero")
    for path, what in ((fifo, "FIFO"), (zero, "character device")):
        code, _, err = cli("plan", path, "--out", tmp_path / "o", memory=GIB + GIB // 2,
                           timeout=60)
        assert code == 2 and what in one_error_line(err) and str(path) in err
        # named on a sweep's command line, it is not hashed either: an error row
        code, out, err = cli("sweep", path, "--out", tmp_path / "s", *FAST,
                             memory=GIB + GIB // 2, timeout=60)
        assert code == 1 and "0 done, 1 failed" in out and what in out, err


def test_a_file_over_the_size_cap_is_refused_unread(tmp_path):
    from wiregrasp_batch.planning.loading import MAX_FILE_BYTES

    sparse = tmp_path / "huge.stl"  # no disk used: a hole of MAX_FILE_BYTES + 1 bytes
    with open(sparse, "wb") as f:
        f.truncate(MAX_FILE_BYTES + 1)
    code, _, err = cli("plan", sparse, "--out", tmp_path / "o", memory=GIB, timeout=60)
    assert code == 2 and "more than" in one_error_line(err)


def test_a_binary_stl_with_an_ascii_looking_header_is_read_as_binary(tmp_path, capsys):
    from wiregrasp_batch.planning.loading import read_stl

    path = box(tmp_path / "solid.stl")
    data = bytearray(open(path, "rb").read())
    data[:80] = b"solid part exported with facet normals".ljust(80, b" ")
    data += b"\0" * 16  # some exporters pad the end
    open(path, "wb").write(bytes(data))
    raw = read_stl(path)
    assert raw.encoding == "binary" and len(raw.triangles) == len(shapes.square())
    code, _, err = run_main(capsys, "plan", path, "--out", tmp_path / "o")
    assert code == 0, err


def test_a_scale_no_part_has_is_named_as_the_cause(tmp_path):
    for name, scale in (("huge", 1e27), ("tiny", 1e-14)):
        path = shapes.write_binary_stl(tmp_path / f"{name}.stl", shapes.square() * scale)
        code, _, err = cli("plan", path, "--out", tmp_path / "o", timeout=120)
        line = one_error_line(err)
        assert code == 2 and "scale" in line and "coordinates span" in line


# -- options and the output folder ----------------------------------------------------------


@pytest.mark.parametrize("args,option", [
    (["--seed", "-1"], "--seed"),
    (["--nconmax", "-5"], "--nconmax"),
    (["--nconmax", "0"], "--nconmax"),
    (["--njmax", "0"], "--njmax"),
    (["--max-quadruples", "0"], "--max-quadruples"),
])
def test_out_of_range_options_name_the_option(tmp_path, capsys, args, option):
    path = box(tmp_path / "box.stl")
    for command, fast in (("run", RUN), ("sweep", FAST)):
        code, _, err = run_main(capsys, command, path, "--out", tmp_path / "o", *fast, *args)
        line = one_error_line(err)
        assert code == 2 and f"{option} must be between" in line


@pytest.mark.parametrize("command", ["plan", "run", "validate", "sweep"])
def test_out_that_is_a_file_is_a_one_line_error_naming_out(tmp_path, capsys, command):
    path = box(tmp_path / "box.stl")
    grasps = tmp_path / "grasps.json"
    grasps.write_text(json.dumps([[{"x_m": 0, "y_m": 0, "dir": [1, 0]}] * 4]))
    taken = tmp_path / "taken"
    taken.write_text("not a folder")
    extra = ["--grasps", grasps] if command == "validate" else []
    fast = {"plan": [], "sweep": FAST}.get(command, RUN)
    code, _, err = run_main(capsys, command, path, "--out", taken, *extra, *fast)
    line = one_error_line(err)
    assert code == 2 and "--out" in line and str(taken) in line and "box.stl" not in line


def test_unwritable_out_is_found_before_any_simulation(tmp_path, capsys, monkeypatch):
    import wiregrasp_batch.pipeline as pipeline

    def no_work(*a, **k):
        raise AssertionError("prepared a part for an --out that cannot be written")

    monkeypatch.setattr(pipeline, "prepare", no_work)
    path = box(tmp_path / "box.stl")
    grasps = tmp_path / "grasps.json"
    grasps.write_text(json.dumps([[{"x_m": 0, "y_m": 0, "dir": [1, 0]}] * 4]))
    (tmp_path / "file").write_text("")
    unwritable = tmp_path / "file" / "out"  # as root, only a non-folder parent stops a write
    code, _, err = run_main(capsys, "validate", path, "--grasps", grasps, "--out", unwritable,
                            *RUN)
    assert code == 2 and "--out cannot be written" in one_error_line(err)


def test_non_utf8_out_and_file_name_work(tmp_path):
    src = box(tmp_path / os.fsdecode(b"b\xe9\xff.stl"))
    out = tmp_path / os.fsdecode(b"out\xff")
    code, outp, err = cli("plan", src, "--out", out, timeout=120)
    assert code == 0, err
    assert (out / "plan.json").exists() and (out / "candidates.png").stat().st_size > 1000


# -- the quadruple cap --------------------------------------------------------------------


def test_quadruple_cap_samples_reproducibly_whatever_the_blocks():
    from wiregrasp_batch.planning.quadruples import find_quadruples

    n = 61
    t = -np.linspace(0, 2 * np.pi, n, endpoint=False)
    xy = np.stack([np.cos(t), np.sin(t)], axis=1) * 0.02
    usable = np.ones(n, bool)
    usable[::7] = False
    args = (xy, usable, [0.0, 0.0], 0.002, 2)
    info = {}
    full = find_quadruples(*args, info=info)
    assert info["n_valid"] == len(full) > 5000
    small_blocks = find_quadruples(*args, chunk=97, block=3000)
    assert np.array_equal(small_blocks, full)  # blocks of triples change nothing
    kept = find_quadruples(*args, max_count=1000, info=info)
    again = find_quadruples(*args, max_count=1000, chunk=97, block=3000)
    assert len(kept) == 1000 and info["n_valid"] == len(full)
    assert np.array_equal(kept, again)  # reproducible, however it was computed
    as_set = set(map(tuple, full.tolist()))
    assert all(tuple(q) in as_set for q in kept.tolist())
    assert np.array_equal(kept, kept[np.lexsort(kept.T[::-1])])  # lexicographic rows
    # A uniform sample: the first points of the kept follow those of all valid ones.
    assert abs(kept[:, 0].mean() - full[:, 0].mean()) < 0.1 * full[:, 0].std()


def test_the_quadruple_cap_bounds_the_memory_whatever_is_valid():
    """1.5 M valid quadruples on a circle of 150 points, 1000 kept: the peak memory of the
    search stays well under what holding every valid one would take (16 bytes each), as it
    must for --n-target 400, where they are hundreds of millions."""
    import tracemalloc

    from wiregrasp_batch.planning.quadruples import find_quadruples

    n = 150
    t = -np.linspace(0, 2 * np.pi, n, endpoint=False)
    xy = np.stack([np.cos(t), np.sin(t)], axis=1) * 0.02
    info = {}
    tracemalloc.start()
    try:
        kept = find_quadruples(xy, np.ones(n, bool), [0.0, 0.0], 0.002, 2, max_count=1000,
                               info=info, chunk=16384, block=50000)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(kept) == 1000 and info["n_valid"] > 10 ** 6
    assert peak < 0.5 * 16 * info["n_valid"], peak


def test_plan_keeps_a_sample_of_the_valid_quadruples_and_says_so(tmp_path, capsys):
    path = box(tmp_path / "box.stl", 40.0)
    code, out, err = run_main(capsys, "plan", path, "--out", tmp_path / "o", "--n-target", "100",
                              "--max-quadruples", "2000")
    assert code == 0, err
    doc = json.load(open(tmp_path / "o" / "plan.json"))
    assert len(doc["quadruples"]) == 2000 < doc["n_valid_quadruples"]
    assert "--max-quadruples" in err and "kept a reproducible random" in err


# -- sweep: folders, stores, locks ------------------------------------------------------------


def test_each_parameter_set_has_its_own_folder_and_report_works_from_anywhere(
        tmp_path, capsys, monkeypatch):
    (tmp_path / "in").mkdir()
    box(tmp_path / "in" / "box.stl")
    monkeypatch.chdir(tmp_path)
    for lift in ("0.3", "0.5"):
        code = main(["sweep", "in", "--out", "out", *FAST, "--lift-s", lift])
        assert code == 0
    capsys.readouterr()
    got = rows(tmp_path / "out" / "results.sqlite", "SELECT params_hash, out_dir FROM parts")
    assert len(got) == 2 and len({d for _, d in got}) == 2
    for _, d in got:
        assert not os.path.isabs(d)  # relative to OUT, not to where the sweep ran
        doc = json.load(open(tmp_path / "out" / d / "results.json"))
        assert doc["params"]["sim"]["lift_s"] in (0.3, 0.5)
    lifts = {json.load(open(tmp_path / "out" / d / "results.json"))["params"]["sim"]["lift_s"]
             for _, d in got}
    assert lifts == {0.3, 0.5}
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert main(["report", "../out"]) == 0
    capsys.readouterr()
    index = open(tmp_path / "out" / "report" / "index.html").read()
    assert index.count('<img class="thumb"') == 4  # 2 parameter sets x 2 pictures


def test_unreadable_files_count_as_failed(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "gone.stl").symlink_to(tmp_path / "nowhere.stl")
    code, out, _ = run_main(capsys, "sweep", tmp_path / "in", "--out", tmp_path / "out", *FAST)
    assert code == 1
    assert "0 done, 1 failed" in out.splitlines()[0]
    (err,) = rows(tmp_path / "out" / "results.sqlite", "SELECT error FROM parts")[0]
    assert "dangling symbolic link" in err


def test_discovery_does_not_follow_folder_links(tmp_path):
    from wiregrasp_batch.sweep.inputs import find_stl_files

    inside = tmp_path / "in"
    (inside / "sub").mkdir(parents=True)
    box(inside / "sub" / "a.stl")
    outside = tmp_path / "outside"
    outside.mkdir()
    box(outside / "b.stl")
    (inside / "loop1").symlink_to(".")
    (inside / "sub" / "loop2").symlink_to("..")
    (inside / "away").symlink_to(outside)
    (inside / "b_link.stl").symlink_to(outside / "b.stl")
    for spec in ([str(inside)], [str(inside / "**" / "*.stl")]):
        found = dict(find_stl_files(spec))
        assert set(found) == {str(inside / "sub" / "a.stl"), str(inside / "b_link.stl")}
        assert found[str(inside / "sub" / "a.stl")] is None
        assert "outside the input folder" in found[str(inside / "b_link.stl")]


def test_glob_over_link_loops_and_a_dangling_link_finishes(tmp_path):
    inside = tmp_path / "in"
    inside.mkdir()
    box(inside / "a.stl")
    for k in range(3):
        (inside / f"loop{k}").symlink_to(".")
    (inside / "dangling.stl").symlink_to(tmp_path / "nothing.stl")
    code, out, err = cli("sweep", str(inside / "**" / "*.stl"), "--out", tmp_path / "out",
                         *FAST, memory=3 * GIB, timeout=300)
    assert code == 1, err
    assert "1 done, 1 failed" in out.splitlines()[0]
    got = dict(rows(tmp_path / "out" / "results.sqlite", "SELECT path, status FROM parts"))
    assert got == {str(inside / "a.stl"): "done", str(inside / "dangling.stl"): "error"}


def _lock_holder(out):
    """The pid a sweep wrote into OUT's lock file once it held the lock (None: none yet)."""
    with contextlib.suppress(OSError, ValueError):
        return int(open(os.path.join(out, ".sweep.lock")).read())
    return None


def test_a_second_sweep_on_a_locked_out_refuses_or_waits(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    for k in range(3):
        box(tmp_path / "in" / f"box{k}.stl", 30.0 + 4 * k)
    out = tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "wiregrasp_batch", "sweep",
                              str(tmp_path / "in"), "--out", str(out), *FAST],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
    try:
        deadline = time.time() + 120
        while (_lock_holder(out) != first.pid and first.poll() is None
               and time.time() < deadline):
            time.sleep(0.05)
        assert first.poll() is None, "the first sweep ended before the second started"
        code, _, err = run_main(capsys, "sweep", tmp_path / "in", "--out", out, *FAST)
        assert code == 2 and "another sweep" in one_error_line(err) and "--wait" in err
        code, stdout, err = run_main(capsys, "sweep", tmp_path / "in", "--out", out, *FAST,
                                     "--wait")
        assert first.wait(timeout=60) == 0  # the waiting one ran once the first had finished
        assert code == 0 and "waiting for the sweep" in err
        assert "0 done, 0 failed, 3 skipped" in stdout
    finally:
        _kill_group(first.pid)
        first.wait()


def _fake_part(sha, params_hash="p" * 16, **kw):
    return {"sha256": sha, "params_hash": params_hash, "path": f"/x/{sha[:4]}.stl",
            "status": "done", "n_combinations": 0, **kw}


def test_store_layout_and_damage_are_found_before_any_part_is_computed(tmp_path, capsys):
    from wiregrasp_batch.sweep.store import APPLICATION_ID, Store

    (tmp_path / "in").mkdir()
    box(tmp_path / "in" / "box.stl")
    # A file written by a newer version (its application id, a higher layout): refused.
    newer = tmp_path / "newer"
    newer.mkdir()
    with sqlite3.connect(newer / "results.sqlite") as c:
        c.execute(f"PRAGMA application_id={APPLICATION_ID}")
        c.execute("PRAGMA user_version=99")
    # A damaged one: pages overwritten.
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    s = Store(str(damaged / "results.sqlite"))
    for k in range(300):
        s.write_part(_fake_part(f"{k:064x}", error="x" * 200))
    s.close()
    data = bytearray(open(damaged / "results.sqlite", "rb").read())
    assert len(data) > 5 * 4096
    data[2 * 4096:4 * 4096] = np.random.default_rng(0).bytes(2 * 4096)
    open(damaged / "results.sqlite", "wb").write(bytes(data))
    # Not a database at all.
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "results.sqlite").write_bytes(b"hello" * 1000)
    for out, what in ((newer, "written by a newer wiregrasp_batch"),
                      (damaged, "the database is damaged"),
                      (foreign, "not a results database (not an SQLite file)")):
        code, _, err = run_main(capsys, "sweep", tmp_path / "in", "--out", out, *FAST)
        line = one_error_line(err)
        assert code == 2 and line.startswith(f"error: {out / 'results.sqlite'}: {what}"), line
        assert not (out / "parts").exists()  # nothing computed


def test_an_older_store_layout_is_migrated_before_computing(tmp_path, capsys):
    from wiregrasp_batch.sweep.store import APPLICATION_ID, SCHEMA

    (tmp_path / "in").mkdir()
    box(tmp_path / "in" / "box.stl")
    out = tmp_path / "out"
    out.mkdir()
    old = SCHEMA.replace("  max_penetration_mm REAL,\n  trusted INTEGER,\n", "")
    assert old != SCHEMA
    with sqlite3.connect(out / "results.sqlite") as c:
        c.executescript(old)
        c.execute(f"PRAGMA application_id={APPLICATION_ID}")  # a store: only its id says so
        c.execute("INSERT INTO part_paths VALUES ('abc', '/old/part.stl')")
    code, _, err = run_main(capsys, "sweep", tmp_path / "in", "--out", out, *FAST)
    assert code == 0, err
    assert "added the columns combinations.max_penetration_mm, combinations.trusted" in err
    assert rows(out / "results.sqlite", "SELECT COUNT(*) FROM combinations")[0][0] == 4
    assert rows(out / "results.sqlite", "SELECT COUNT(*) FROM part_paths")[0][0] == 2
    assert rows(out / "results.sqlite", "PRAGMA user_version")[0][0] >= 1


def test_report_trusts_nothing_in_an_edited_database(tmp_path, capsys):
    from wiregrasp_batch.sweep.store import Store

    out = tmp_path / "sweep" / "out"
    out.mkdir(parents=True)
    pics = tmp_path / "pics"  # a folder of pictures outside OUT
    pics.mkdir()
    (pics / "candidates.png").write_bytes(b"\x89PNG fake")
    legit = out / "parts" / "box-0123456789-abcdef01"
    legit.mkdir(parents=True)
    (legit / "candidates.png").write_bytes(b"\x89PNG fake")
    s = Store(str(out / "results.sqlite"))
    s.write_part(_fake_part("../../../z", params_hash="abcdef", out_dir=str(pics),
                            path="/x/<img src=y onerror=alert(1)>.stl", n_fall="<b>bold</b>",
                            success_rate="<img src=x onerror=alert(2)>", wall_s="<i>",
                            error="</td><script>alert(3)</script>"))
    s.write_part(_fake_part("0123456789" + "0" * 54, out_dir="parts/" + legit.name))
    s.write_part(_fake_part("1" * 64, out_dir="../../.."))
    s.close()
    before = {p for p in tmp_path.rglob("*") if out not in p.parents}
    assert main(["report", str(out)]) == 0
    capsys.readouterr()
    after = {p for p in tmp_path.rglob("*") if out not in p.parents}
    assert after == before  # nothing written outside OUT
    index = open(out / "report" / "index.html").read()
    for raw in ("<script>alert", "<b>bold", "<img src=x", "<img src=y", "<i>"):
        assert raw not in index
    assert "&lt;img src=y onerror=alert(1)&gt;.stl" in index
    assert index.count('<img class="thumb"') == 1  # the legitimate part's picture only
    assert all(p.parent == out / "report" / "img" for p in (out / "report" / "img").iterdir())


def test_non_utf8_file_names_are_stored_and_reported(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    box(tmp_path / "in" / os.fsdecode(b"caf\xe9-\xff.stl"))
    code, stdout, err = run_main(capsys, "sweep", tmp_path / "in", "--out", tmp_path / "out",
                                 *FAST)
    assert code == 0, err
    (path, out_dir), = rows(tmp_path / "out" / "results.sqlite",
                            "SELECT path, out_dir FROM parts WHERE status='done'")
    assert path.endswith("caf\\xe9-\\xff.stl") and "caf\\xe9-\\xff.stl" in stdout
    assert out_dir.startswith("parts/caf_-_-")
    assert main(["report", str(tmp_path / "out")]) == 0


# -- processes: kills and Ctrl-C --------------------------------------------------------------


def _start_sweep(tmp_path, parts, n_done, slow=(), then=None):
    """A sweep of ``parts`` (name: triangles) in its own process group, returned once
    ``n_done`` of them are in its store and the file ``then`` (a glob under OUT) exists;
    ``slow``: options that lengthen each validation."""
    (tmp_path / "in").mkdir()
    for name, tris in parts.items():
        shapes.write_binary_stl(tmp_path / "in" / name, tris)
    db = tmp_path / "out" / "results.sqlite"
    cmd = [sys.executable, "-m", "wiregrasp_batch", "sweep", str(tmp_path / "in"), "--out",
           str(tmp_path / "out"), *[a for a in FAST if a != "--quiet"], *slow]
    (tmp_path / "tmp").mkdir()  # the sweep's temporary folder: what a kill leaves there
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_limit_memory(4 * GIB),
                            env={**os.environ, "TMPDIR": str(tmp_path / "tmp")})
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        with contextlib.suppress(sqlite3.Error):
            if (db.exists() and rows(db, "SELECT COUNT(*) FROM parts")[0][0] >= n_done
                    and (then is None or any((tmp_path / "out").glob(then)))):
                break
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep finished before it could be stopped"
    assert len(_group_members(proc.pid)) >= 3  # driver, worker, resource tracker
    return proc


def _stop(proc, how: str) -> str:
    """Stop the sweep as ``how`` does; returns its stderr once nothing of it is left."""
    try:
        if how == "SIGINT":  # Ctrl-C in a terminal: the whole foreground group gets it
            os.killpg(proc.pid, signal.SIGINT)
        else:  # kill, the OOM killer, a batch scheduler: the driver alone
            os.kill(proc.pid, getattr(signal, how))
        _, err = proc.communicate(timeout=60)
        left = _wait_group_gone(proc.pid)
        assert not left, f"left behind after {how}: {left}"
    finally:
        _kill_group(proc.pid)
    return err


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM"])
def test_killing_the_driver_takes_its_workers_down(tmp_path, how):
    parts = {f"box{k}.stl": shapes.square(30.0 + 4 * k, 8.0) for k in range(5)}
    parts["l.stl"] = shapes.l_shape()  # not convex: CoACD runs in a subprocess of the worker
    proc = _start_sweep(tmp_path, parts, 1)
    err = _stop(proc, how)
    assert os.listdir(tmp_path / "tmp") == []  # no temporary folder of CoACD's left
    if how == "SIGKILL":
        assert proc.returncode == -signal.SIGKILL
        assert "leaked" not in err and "Warning" not in err, err  # the resource tracker
        return
    assert proc.returncode == 128 + signal.SIGTERM
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("[")]  # progress
    assert lines == [f"error: {tmp_path / 'out'}: terminated"], err


def _proc_stat(pid: int):
    """(state letter, parent pid, cumulative CPU ticks) of process ``pid``, None if gone."""
    with contextlib.suppress(OSError, IndexError):
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return fields[0], int(fields[1]), int(fields[11]) + int(fields[12])
    return None


def _idle_worker(pgid: int, cache: str):
    """The pid of the sweep's worker once it is idle: its part's decomposition is in the
    cache (its last step), it has no child (the CoACD process) and it sleeps; else None."""
    if not any(name.endswith(".npz") for _, _, names in os.walk(cache) for name in names):
        return None
    members = _group_members(pgid)
    for pid in members:
        with contextlib.suppress(OSError):
            if b"spawn_main" not in open(f"/proc/{pid}/cmdline", "rb").read():
                continue
            st = _proc_stat(pid)
            if st and st[0] == "S" and not any((_proc_stat(c) or ("", 0))[1] == pid
                                               for c in members):
                return pid
    return None


def test_ctrl_c_while_the_worker_is_idle_prints_one_line(tmp_path):
    """One part: the worker prepares it and waits for work that never comes, while the driver
    validates (48 grasps lifted 3 s to the end keep it busy); a Ctrl-C to the whole group then
    is one line."""
    (tmp_path / "in").mkdir()
    shapes.write_binary_stl(tmp_path / "in" / "box.stl", shapes.square(30.0, 8.0))
    cache = tmp_path / "cache"  # the sweep's own: its one entry is this part's
    cmd = [sys.executable, "-m", "wiregrasp_batch", "sweep", str(tmp_path / "in"), "--out",
           str(tmp_path / "out"), *[a for a in FAST if a != "--quiet"],
           "--lift-s", "3", "--full-lift", "--max-combinations", "48"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_limit_memory(4 * GIB),
                            env={**os.environ, "WIREGRASP_CACHE_DIR": str(cache)})
    try:
        deadline = time.time() + 300
        while (_idle_worker(proc.pid, str(cache)) is None and proc.poll() is None
               and time.time() < deadline):
            time.sleep(0.02)
        assert proc.poll() is None, "the sweep finished before it could be stopped"
    except BaseException:
        _kill_group(proc.pid)
        raise
    err = _stop(proc, "SIGINT")
    assert proc.returncode == 128 + signal.SIGINT
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("[")]  # progress
    assert lines == [f"error: {tmp_path / 'out'}: interrupted"], err


def test_fault_injection_sweep(tmp_path):
    """Good parts beside every kind of bad file: all recorded, each failure with its reason,
    exit 1, nothing left running."""
    d = tmp_path / "in"
    d.mkdir()
    good = [box(d / "box0.stl"), box(d / "box1.stl", 34.0),
            box(d / os.fsdecode(b"n\xe9\xffutf8.stl"), 38.0)]
    os.mkfifo(d / "fifo.stl")
    (d / "zero.stl").symlink_to("/dev/zero")
    (d / "loop").symlink_to(".")  # a folder loop: never followed
    (d / "self.stl").symlink_to("self.stl")  # a link loop
    (d / "dangling.stl").symlink_to(tmp_path / "missing.stl")
    # Unreadable: root reads any file whatever its mode, so a socket stands in for it.
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(d / "socket.stl"))
    bad = {"fifo.stl": "FIFO", "zero.stl": "outside the input folder",
           "self.stl": "symbolic link loop", "dangling.stl": "dangling symbolic link",
           "socket.stl": "socket", "broken.stl": "truncated binary STL"}
    data = open(good[0], "rb").read()
    (d / "broken.stl").write_bytes(data[:len(data) // 2])
    if os.geteuid() != 0:
        box(d / "noperm.stl")
        os.chmod(d / "noperm.stl", 0)
        bad["noperm.stl"] = "Permission denied"
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "wiregrasp_batch", "sweep", str(d), "--out", str(out), *FAST]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, preexec_fn=_limit_memory(4 * GIB))
    try:
        stdout, stderr = proc.communicate(timeout=400)
        left = _wait_group_gone(proc.pid)
    finally:
        _kill_group(proc.pid)
        sock.close()
    assert proc.returncode == 1, stderr
    assert not left, f"left behind: {left}"
    assert b"Traceback" not in stderr
    first = stdout.decode().splitlines()[0]
    assert f"3 done, {len(bad)} failed" in first
    got = rows(out / "results.sqlite", "SELECT path, status, error FROM parts")
    by_name = {os.path.basename(p): (s, e) for p, s, e in got}
    assert len(got) == 3 + len(bad)
    assert sorted(n for n, (s, _) in by_name.items() if s == "done") == sorted(
        os.path.basename(os.fsencode(p)).decode("utf-8", "backslashreplace") for p in good)
    for name, reason in bad.items():
        status, error = by_name[name]
        assert status == "error" and reason in error, (name, error)
    assert rows(out / "results.sqlite", "SELECT COUNT(*) FROM combinations")[0][0] == 12


def test_a_worker_that_dies_fails_its_part_only(tmp_path, monkeypatch):
    """A worker killed while preparing a part (CoACD aborting, the OOM killer): that part is
    retried once, then an error row; the others finish."""
    from wiregrasp_batch.params import Config, SimParams
    from wiregrasp_batch.sweep import driver, tasks

    (tmp_path / "mod").mkdir()
    (tmp_path / "mod" / "dying_worker.py").write_text(
        "import os\n"
        "from wiregrasp_batch.sweep.tasks import prepare_part\n"
        "def prepare(path, *args):\n"
        "    if 'box1' in path:\n"
        "        os._exit(3)\n"
        "    return prepare_part(path, *args)\n")
    monkeypatch.syspath_prepend(str(tmp_path / "mod"))  # spawn passes sys.path on
    import dying_worker

    monkeypatch.setattr(tasks, "prepare_part", dying_worker.prepare)
    (tmp_path / "in").mkdir()
    for k in range(3):
        box(tmp_path / "in" / f"box{k}.stl", 30.0 + 4 * k)
    config = Config(sim=SimParams(backend="mujoco", lift_s=0.3, settle_s=0.05,
                                  max_combinations=4))
    res = driver.run_sweep([str(tmp_path / "in")], str(tmp_path / "out"), config, workers=1)
    got = {os.path.basename(r.path): (r.status, r.error) for r in res.rows}
    assert got == {"box0.stl": ("done", None), "box2.stl": ("done", None),
                   "box1.stl": ("error", "worker process died while preparing this part")}
