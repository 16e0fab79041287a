"""Hostile files and faults: links planted where outputs go, another program's database, a file
changed while a sweep runs, bad grasp files and options, a full disk, an early Ctrl-C. Each
ends with one clear line (or an error row naming the file), nothing outside OUT changed and
nothing finished lost."""

import contextlib
import errno
import hashlib
import json
import os
import signal
import sqlite3
import stat
import subprocess
import sys
import time

import numpy as np
import pytest
import shapes
from helpers import SHORT_ARGS, assert_error_line, known_placements, run_cli, write_box

from wiregrasp_batch.files import write_atomic

FAST = ["--backend", "mujoco", *SHORT_ARGS, "--max-combinations", "4", "--trials", "0",
        "--workers", "1", "--quiet"]
RUN = FAST[:-3]  # run and validate take no --workers, --quiet


def digest(path) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def tree(folder) -> dict:
    """Every path under ``folder`` (links not followed) -> its bytes' digest (None: folder)."""
    out = {}
    for dirpath, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = os.path.join(dirpath, name)
            out[p] = digest(p) if os.path.isfile(p) and not os.path.islink(p) else None
    return out


def rows(db, sql):
    with contextlib.closing(sqlite3.connect(db)) as c:
        return c.execute(sql).fetchall()


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """A finished sweep of one box (OUT), and its input folder."""
    from wiregrasp_batch.params import Config, SimParams, TrialParams
    from wiregrasp_batch.sweep.driver import run_sweep

    base = tmp_path_factory.mktemp("swept")
    (base / "in").mkdir()
    write_box(base / "in")
    config = Config(sim=SimParams(backend="mujoco", lift_s=0.3, settle_s=0.05,
                                  max_combinations=4), trials=TrialParams(trials=0))
    res = run_sweep([str(base / "in")], str(base / "out"), config, workers=1)
    assert res.done == 1
    return base / "out", base / "in"


def copy_of(tmp_path, out):
    import shutil

    dst = tmp_path / "out"
    shutil.copytree(out, dst, symlinks=True)
    return dst


# -- the one writer ------------------------------------------------------------------------


def test_the_writer_replaces_a_planted_link_and_keeps_the_umask(tmp_path):
    from wiregrasp_batch.physics.cache import save_pieces

    victim = tmp_path / "victim"
    victim.write_text("keep")
    out = tmp_path / "out"
    out.mkdir()
    (out / "plan.json").symlink_to(victim)
    old = os.umask(0o022)
    try:
        write_atomic(out / "plan.json", "{}")
        cached = save_pieces(str(tmp_path / "cache"), "k", [(np.eye(3), np.array([[0, 1, 2]]))])
        os.umask(0o077)
        write_atomic(out / "private", b"x")
    finally:
        os.umask(old)
    assert victim.read_text() == "keep" and not (out / "plan.json").is_symlink()
    assert (out / "plan.json").read_text() == "{}"
    for path, mode in ((out / "plan.json", 0o644), (cached, 0o644), (out / "private", 0o600)):
        assert stat.S_IMODE(os.stat(path).st_mode) == mode, path

    def full(f):
        f.write(b"half")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError) as e:
        write_atomic(out / "results.json", full)
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(out / "results.json")
    assert sorted(os.listdir(out)) == ["plan.json", "private"]  # no temporary file left


# -- 1. planted links ----------------------------------------------------------------------


def test_a_planted_lock_or_store_link_is_refused_and_its_target_untouched(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    write_box(tmp_path / "in")
    victim = tmp_path / "victim"
    victim.write_text("precious\n")
    for name, plant in ((".sweep.lock", "symlink"), (".sweep.lock", "hardlink"),
                        ("results.sqlite", "symlink"), ("results.sqlite-wal", "symlink")):
        out = tmp_path / f"out-{plant}-{name}"
        out.mkdir()
        if plant == "symlink":
            (out / name).symlink_to(victim)
        else:
            os.link(victim, out / name)
        code, _, err = run_cli(capsys, "sweep", tmp_path / "in", "--out", out, *FAST)
        said = assert_error_line(code, err, out / name)
        assert ("symbolic link" if plant == "symlink" else "hard links") in said
        assert victim.read_text() == "precious\n"
        assert not (out / "parts").exists()


def test_run_replaces_links_planted_in_its_out_folder(tmp_path, capsys):
    stl = write_box(tmp_path)
    out = tmp_path / "o"
    out.mkdir()
    victims = {}
    for name in ("scene.xml", "results.json", "plan.json", "combinations.csv",
                 "best_grasp.png", "candidates.png", "best_grasp.json", "grasp_0_bed.glb",
                 "grasp_0_bed.stl", "grasp_0.json"):
        victims[name] = tmp_path / f"victim-{name}"
        victims[name].write_text("precious")
        (out / name).symlink_to(victims[name])
    code, _, err = run_cli(capsys, "run", stl, "--out", out, *RUN, "--max-combinations", "2",
                           "--export-grasp", "0")
    assert code == 0, err
    for name, victim in victims.items():
        assert victim.read_text() == "precious", name
        assert (out / name).is_file() and not (out / name).is_symlink(), name
    assert "<mujoco" in (out / "scene.xml").read_text()


def test_a_copys_files_replace_links_planted_for_them(tmp_path, capsys):
    """A box and its translated copy: the copy's pictures are copied from the first's, its
    other files written as the first's are; a link planted at any of them (or at
    bodies.json) is replaced, its target untouched."""
    box = shapes.box((0, 0), (30, 20, 10))
    stl = shapes.write_binary_stl(tmp_path / "two.stl", np.concatenate([box, box + [60, 0, 0]]))
    out = tmp_path / "o"
    (out / "body_1").mkdir(parents=True)
    planted = {out / "bodies.json": None}
    planted.update({out / "body_1" / n: None for n in (
        "candidates.png", "best_grasp.png", "best_grasp.json", "results.json", "plan.json",
        "scene.xml")})
    for k, link in enumerate(planted):
        planted[link] = tmp_path / f"victim{k}"
        planted[link].write_text("precious")
        link.symlink_to(planted[link])
    code, _, err = run_cli(capsys, "run", stl, "--out", out, *RUN, "--max-combinations", "2")
    assert code == 0, err
    assert json.loads((out / "bodies.json").read_text())["bodies"][1]["copy_of"] == 0
    for link, victim in planted.items():
        assert victim.read_text() == "precious", link
        assert link.is_file() and not link.is_symlink(), link
    for n in ("candidates.png", "best_grasp.png"):  # the first's pictures, copied
        assert (out / "body_1" / n).read_bytes() == (out / "body_0" / n).read_bytes()


def test_a_link_planted_for_a_body_folder_is_refused(tmp_path, capsys):
    two = np.concatenate([shapes.box((0, 0)), shapes.box((60, 0))])
    stl = shapes.write_binary_stl(tmp_path / "two.stl", two)
    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "o"
    out.mkdir()
    (out / "body_0").symlink_to(outside)
    code, _, err = run_cli(capsys, "plan", stl, "--out", out)
    assert "symbolic link" in assert_error_line(code, err, out / "body_0")
    assert os.listdir(outside) == []


def test_a_link_planted_for_the_parts_folder_is_an_error_row(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    write_box(tmp_path / "in")
    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "parts").symlink_to(outside)
    code, stdout, err = run_cli(capsys, "sweep", tmp_path / "in", "--out", out, *FAST)
    assert code == 1 and "Traceback" not in err
    (error,), = rows(out / "results.sqlite", "SELECT error FROM parts")
    assert error.startswith(f"{out / 'parts'}: is a symbolic link")
    assert os.listdir(outside) == []


def test_report_never_writes_through_a_planted_link(tmp_path, capsys, swept):
    outside = tmp_path / "outside"
    outside.mkdir()
    victim = tmp_path / "victim.html"
    victim.write_text("precious")
    out = copy_of(tmp_path, swept[0])
    (out / "report").symlink_to(outside)  # the folder: refused
    code, _, err = run_cli(capsys, "report", out)
    assert "symbolic link" in assert_error_line(code, err, out / "report")
    (out / "report").unlink()
    (out / "report").mkdir()
    (out / "report" / "img").symlink_to(outside)
    code, _, err = run_cli(capsys, "report", out)
    assert "symbolic link" in assert_error_line(code, err, out / "report" / "img")
    (out / "report" / "img").unlink()
    (out / "report" / "index.html").symlink_to(victim)  # a file: replaced
    code, _, err = run_cli(capsys, "report", out)
    assert code == 0, err
    assert victim.read_text() == "precious" and os.listdir(outside) == []
    assert "<table" in (out / "report" / "index.html").read_text()


# -- 2. another program's database ---------------------------------------------------------


@pytest.mark.parametrize("user_version", [0, 1])
def test_another_programs_database_is_refused_byte_for_byte_untouched(tmp_path, capsys,
                                                                      user_version):
    (tmp_path / "in").mkdir()
    write_box(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    db = out / "results.sqlite"
    with contextlib.closing(sqlite3.connect(db)) as c:
        c.execute("CREATE TABLE users (name TEXT, password TEXT)")
        c.execute("INSERT INTO users VALUES ('ada', 'secret')")
        c.execute(f"PRAGMA user_version={user_version}")
        c.commit()
    before = digest(db)
    for argv in (["report", out], ["sweep", tmp_path / "in", "--out", out, *FAST]):
        code, _, err = run_cli(capsys, *argv)
        said = assert_error_line(code, err, db)
        assert said.startswith("a database of another program (tables users)"), said
        assert digest(db) == before
    assert sorted(os.listdir(out)) == [".sweep.lock", "results.sqlite"]  # no journal, no report


def test_an_empty_file_or_database_is_initialised_and_nothing_rewritten(tmp_path):
    from wiregrasp_batch.sweep.store import APPLICATION_ID, Store

    (tmp_path / "empty.sqlite").write_bytes(b"")
    with contextlib.closing(sqlite3.connect(tmp_path / "blank.sqlite")) as c:  # no entry
        c.execute("CREATE TABLE x (a)")
        c.execute("DROP TABLE x")
        c.commit()
    for name in ("empty.sqlite", "blank.sqlite"):
        Store(str(tmp_path / name)).close()
        assert rows(tmp_path / name, "PRAGMA application_id") == [(APPLICATION_ID,)], name
        before = digest(tmp_path / name)
        Store(str(tmp_path / name)).close()  # nothing to change: nothing written
        assert digest(tmp_path / name) == before


# -- 3. a file changed while the sweep runs -------------------------------------------------


SWAPPING_WORKER = '''
import os
import sys

sys.path.insert(0, {tests!r})
import shapes

from wiregrasp_batch.sweep.tasks import prepare_part

def prepare(path, *args):
    """Rewrite b.stl (once) and c.stl (every time) just before the worker reads it: the
    file changes between the driver hashing it and the worker reading it."""
    name = os.path.basename(path)
    marker = path + ".swapped"
    if name == "c.stl" or (name == "b.stl" and not os.path.exists(marker)):
        n = len(open(marker).read()) if os.path.exists(marker) else 0
        side = 44.0 if name == "b.stl" else 50.0 + n
        shapes.write_binary_stl(path, shapes.square(side, 8.0))
        with open(marker, "a") as f:
            f.write("x")
    return prepare_part(path, *args)
'''


def test_a_file_changed_mid_sweep_is_stored_under_what_was_read(tmp_path, monkeypatch):
    from wiregrasp_batch.params import Config, SimParams, TrialParams
    from wiregrasp_batch.sweep import driver, jobs, tasks

    (tmp_path / "mod").mkdir()
    (tmp_path / "mod" / "swapping_worker.py").write_text(SWAPPING_WORKER.format(
        tests=os.path.dirname(os.path.abspath(__file__))))
    monkeypatch.syspath_prepend(str(tmp_path / "mod"))  # spawn passes sys.path on
    import swapping_worker

    monkeypatch.setattr(tasks, "prepare_part", swapping_worker.prepare)
    src = tmp_path / "in"
    src.mkdir()
    write_box(src, "a.stl")
    b = shapes.write_binary_stl(src / "b.stl", shapes.square(36.0, 8.0))
    original = open(b, "rb").read()
    out = tmp_path / "out"
    config = Config(sim=SimParams(backend="mujoco", lift_s=0.3, settle_s=0.05,
                                  max_combinations=2), trials=TrialParams(trials=0))
    res = driver.run_sweep([str(src)], str(out), config, workers=1)
    assert (res.done, res.failed) == (2, 0)
    old, new = hashlib.sha256(original).hexdigest(), digest(b)
    assert old != new
    db = out / "results.sqlite"
    (sha, out_dir), = rows(db, "SELECT sha256, out_dir FROM parts WHERE path LIKE '%b.stl'")
    assert sha == new and new[:10] in out_dir  # the row and folder: the content read
    for name in ("plan.json", "results.json"):
        assert json.loads((out / out_dir / name).read_text())["sha256"] == new
    assert not any(old[:10] in p for p in os.listdir(out / "parts"))
    assert (old,) not in rows(db, "SELECT sha256 FROM part_paths")

    # Restored, the old content is computed, not skipped; a file changing on every read
    # (still being written) becomes an error row under its path, never under a content hash.
    open(b, "wb").write(original)
    shapes.write_binary_stl(src / "c.stl", shapes.square(40.0, 8.0))
    res = driver.run_sweep([str(src)], str(out), config, workers=1)
    assert (res.done, res.failed, res.skipped) == (1, 1, 1)
    got = {r.sha256: r for r in res.rows}
    assert got[old].status == "done"
    (error_row,) = [r for r in res.rows if r.status == "error"]
    assert error_row.sha256 == jobs.path_key(str(src / "c.stl"))
    assert "changed 2 times while the sweep ran" in error_row.error
    assert len(rows(db, "SELECT * FROM parts WHERE status='done'")) == 3


HEADER_WORKER = '''
import os

from wiregrasp_batch.sweep.tasks import prepare_part

def prepare(path, *args):
    """Rewrite the file's 80-byte header (once) just before the first worker reads it: the
    file's hash changes, its bodies do not."""
    marker = path + ".swapped"
    if not os.path.exists(marker):
        with open(path, "r+b") as f:
            f.write(b"rewritten".ljust(80, b" "))
        open(marker, "w").close()
    return prepare_part(path, *args)
'''


def test_a_file_of_several_bodies_changed_mid_sweep_keeps_every_body(tmp_path, monkeypatch):
    """A file of two bodies whose header is rewritten while the sweep runs: each body is
    found again and computed, none is dropped."""
    from wiregrasp_batch.params import Config, SimParams, TrialParams
    from wiregrasp_batch.sweep import driver, tasks

    (tmp_path / "mod").mkdir()
    (tmp_path / "mod" / "header_worker.py").write_text(HEADER_WORKER)
    monkeypatch.syspath_prepend(str(tmp_path / "mod"))  # spawn passes sys.path on
    import header_worker

    monkeypatch.setattr(tasks, "prepare_part", header_worker.prepare)
    src = tmp_path / "in"
    src.mkdir()
    two = shapes.write_binary_stl(src / "two.stl", np.concatenate(
        [shapes.box((0, 0), (30, 20, 10)), shapes.box((80, 0), (24, 24, 10))]))
    config = Config(sim=SimParams(backend="mujoco", lift_s=0.3, settle_s=0.05,
                                  max_combinations=2), trials=TrialParams(trials=0))
    res = driver.run_sweep([str(src)], str(out := tmp_path / "out"), config, workers=1)
    assert os.path.exists(two + ".swapped")  # the file did change under the sweep
    assert (res.done, res.failed) == (2, 0)
    assert len(rows(out / "results.sqlite", "SELECT * FROM parts WHERE status='done'")) == 2


# -- 4. bad grasp files and options ---------------------------------------------------------


def _hooks(xy, d):
    return [[{"x_m": float(p[0]), "y_m": float(p[1]), "dir": [float(v[0]), float(v[1])]}
             for p, v in zip(g, dg, strict=True)] for g, dg in zip(xy, d, strict=True)]


def test_bad_grasp_files_are_one_line_before_any_work(tmp_path, capsys, monkeypatch):
    from wiregrasp_batch.planning import loading

    stl = write_box(tmp_path)
    good = _hooks(*known_placements())
    hook = good[0][0]
    cases = {
        "nested.json": ("[" * 5000, "not valid JSON (nested too deeply)"),
        "string.json": (json.dumps([[{**hook, "x_m": "0.01"}] + good[0][1:]]),
                        "grasp 0 hook 0: needs x_m, y_m and dir [dx, dy], all numbers"),
        "bool.json": (json.dumps([good[0][:3] + [{**hook, "dir": [True, 0]}]]),
                      "grasp 0 hook 3: needs x_m, y_m and dir [dx, dy], all numbers"),
        "huge.json": ('[[{"x_m": 1' + "0" * 400 + ', "y_m": 0, "dir": [1, 0]}' +
                      ', {"x_m": 0, "y_m": 0, "dir": [1, 0]}' * 3 + "]]",
                      "grasp 0 hook 0: non-finite position or zero direction"),
        "far.json": (json.dumps([[{**hook, "y_m": 1e300}] + good[0][1:]]),
                     "grasp 0 hook 0: 1e+300 m from the part frame's origin, beyond the 1000 m "
                     "of any hook"),
        "many.json": (json.dumps(good * 2), "holds more than the 5 grasps a grasps file "
                                            "may hold; split it into several files"),
        "long.json": (json.dumps([[]] * 6), "holds 6 grasps, more than the 5 a grasps file "
                                            "may hold; split it into several files"),
    }
    monkeypatch.setattr(loading, "MAX_GRASPS", 5)
    for name, (text, _) in cases.items():
        (tmp_path / name).write_text(text)
    sparse = tmp_path / "big.json"  # a hole: no disk used
    with open(sparse, "wb") as f:
        f.truncate(loading.MAX_GRASPS_BYTES + 1)
    cases["big.json"] = (None, f"file is {loading.MAX_GRASPS_BYTES + 1} bytes, more than the "
                               f"{loading.MAX_GRASPS_BYTES} bytes of the largest grasps file "
                               f"accepted")
    os.mkfifo(tmp_path / "fifo.json")
    cases["fifo.json"] = (None, "is a FIFO (named pipe), not a regular file")
    for name, (_, message) in cases.items():
        code, _, err = run_cli(capsys, "validate", stl, "--grasps", tmp_path / name, "--out",
                               tmp_path / "o", *RUN)
        assert assert_error_line(code, err, tmp_path / name) == message
    assert not (tmp_path / "o").exists()


def test_validate_honours_max_combinations_and_notes_hooks_off_the_part(tmp_path, capsys):
    """Five grasps (a hook far off, a hook inside the box, the three known ones), a seeded 3
    validated (with seed 0: the file's grasps 2, 3, 4): each keeps its place in the file as
    its number in results.json, combinations.csv and the answer; the notes name the hooks
    off the part by their place in the file."""
    import csv

    from wiregrasp_batch.planning.quadruples import select_subset

    stl = write_box(tmp_path)
    xy, d = known_placements()
    far, inside = xy[0].copy(), xy[0].copy()
    far[2] = [5.0, 0.0]  # 5 m away
    inside[1] = [0.0, 0.005]  # in the middle of the box
    given_xy, given_d = np.concatenate([[far, inside], xy]), np.concatenate([d[:2], d])
    grasps = tmp_path / "grasps.json"
    grasps.write_text(json.dumps(_hooks(given_xy, given_d)))
    code, _, err = run_cli(capsys, "validate", stl, "--grasps", grasps, "--out", tmp_path / "o",
                           *RUN, "--max-combinations", "3")
    assert code == 0, err
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    s = doc["summary"]
    assert s["n_combinations"] == 3 and s["n_valid_combinations"] == 5
    numbers = [c["grasp"] for c in doc["combinations"]]
    assert numbers == select_subset(5, 3, 0).tolist() == [2, 3, 4]
    for c in doc["combinations"]:  # the hooks are the file's grasp of that number
        assert [[h["x_m"], h["y_m"]] for h in c["hooks"]] == given_xy[c["grasp"]].tolist()
    with open(tmp_path / "o" / "combinations.csv", newline="") as f:
        assert [int(r["grasp"]) for r in csv.DictReader(f)] == numbers
    # the answer: the known level grasp, the file's grasp 2, and best_grasp.json holds it
    assert doc["best"]["grasp"] == 2
    sent = json.loads((tmp_path / "o" / "best_grasp.json").read_text())["grasps"][0]["hooks"]
    assert [[h["x_m"], h["y_m"]] for h in sent] == given_xy[2].tolist()
    assert {h["grasp"] for h in sent} == {2}
    warned = [ln for ln in err.splitlines() if ln.startswith("warning: ")]
    assert any("grasp 0 hook 2 is 49" in ln and "tip lengths" in ln for ln in warned), err
    assert any("grasp 1 hook 1 lies inside the part's outline" in ln for ln in warned), err
    assert sum("grasp 0 hook 2" in n or "grasp 1 hook 1" in n for n in s["notes"]) == 2


def _numeric_options_outside_the_dataclasses():
    """(command, option, values) of every number option that is not a parameter field."""
    import argparse
    import dataclasses

    from wiregrasp_batch.cli import _export_arg, build_parser
    from wiregrasp_batch.params import PlanParams, SceneParams, SimParams, TrialParams

    generated = {(f.name, f.metadata["help"]) for c in (PlanParams, SceneParams, SimParams,
                                                          TrialParams)
                 for f in dataclasses.fields(c)}
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    out = []
    for command, p in sub.choices.items():
        for a in p._actions:
            if any(a.dest == name and (a.help or "").startswith(h) for name, h in generated):
                continue  # an option made from a parameter field: test_cli.py feeds those
            if a.option_strings and a.type in (int, float, _export_arg):
                values = ["-1000000000000", "1000000000000"] + (["nan"] if a.type is float
                                                                  else [])
                out.append((command, a.option_strings[0], values))
    return out


def test_every_number_option_outside_the_dataclasses_refuses_absurd_values(tmp_path, capsys):
    stl = write_box(tmp_path)
    cases = _numeric_options_outside_the_dataclasses()
    assert {o for _, o, _ in cases} >= {"--workers", "--export-grasp", "--sizes", "--nstep",
                                        "--lift-s", "--trials", "--rule-combinations"}
    for command, option, values in cases:
        head = {"sweep": [tmp_path], "bench": ["--parts", stl]}.get(command, [stl])
        extra = ["--grasps", tmp_path / "g.json"] if command == "validate" else []
        for value in values:
            code, _, err = run_cli(capsys, command, *head, "--out", tmp_path / "o", *extra,
                                   option, value)
            assert code == 2, (command, option, value, err)
            lines = err.splitlines()
            assert len(lines) == 1 and option in lines[0] and "Traceback" not in err, lines
    assert not (tmp_path / "o").exists()


# -- 5. a full disk -------------------------------------------------------------------------


def test_a_store_write_failing_on_a_full_disk_keeps_the_original_error(tmp_path):
    """SQLite rolls a transaction back itself when the disk is full; the store's own ROLLBACK
    then has nothing to roll back and must not hide the error."""
    from wiregrasp_batch.errors import OutputError
    from wiregrasp_batch.sweep.store import Store

    db = str(tmp_path / "results.sqlite")
    store = Store(db)
    store.write_part({"sha256": "a" * 64, "params_hash": "p", "path": "/a.stl",
                      "status": "done", "n_combinations": 0})

    class FullDisk:
        def __init__(self, conn):
            self.conn = conn

        def __getattr__(self, name):
            return getattr(self.conn, name)

        def execute(self, sql, *args):
            if sql.startswith("INSERT INTO parts"):
                self.conn.execute("ROLLBACK")  # as SQLite does on SQLITE_FULL
                raise sqlite3.OperationalError("database or disk is full")
            return self.conn.execute(sql, *args)

    real = store.conn
    store.conn = FullDisk(real)
    with pytest.raises(OutputError) as e:
        store.write_part({"sha256": "b" * 64, "params_hash": "p", "path": "/b.stl",
                          "status": "done", "n_combinations": 0})
    assert e.value.path == db and "database or disk is full" in e.value.message
    store.conn = real
    assert [p["sha256"] for p in store.parts()] == ["a" * 64]  # nothing finished lost
    store.close()


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MB tmpfs mounted at tmp_path/disk (root only, where mounting is allowed)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk)],
                       capture_output=True)
    if r.returncode:
        pytest.skip("cannot mount a tmpfs here (needs root): the injected ENOSPC tests remain")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def _fill(disk, leave_bytes: int):
    """Fill the file system of ``disk`` up to ``leave_bytes`` free; returns the filler."""
    filler = disk / "filler"
    with open(filler, "wb", buffering=0) as f:
        with contextlib.suppress(OSError):
            while True:
                f.write(b"\0" * (1 << 16))
    st = os.statvfs(disk)
    os.truncate(filler, max(0, os.path.getsize(filler) - leave_bytes + st.f_bavail *
                            st.f_frsize))
    return filler


def test_a_full_disk_ends_the_sweep_with_one_line_naming_the_file(tmp_path, capsys,
                                                                   small_disk):
    (tmp_path / "in").mkdir()
    for k in range(3):
        shapes.write_binary_stl(tmp_path / "in" / f"box{k}.stl", shapes.square(30.0 + 4 * k))
    outside = tree(tmp_path / "in")
    small = [*FAST, "--n-target", "24"]  # parts of ~130 kB (a few quadruples)
    # A few KB free: the store cannot even be made.
    filler = _fill(small_disk, 8 << 10)
    out = small_disk / "out"
    code, _, err = run_cli(capsys, "sweep", tmp_path / "in", "--out", out, *small)
    lines = err.splitlines()
    assert code == 1 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"error: {out}") and ("full" in err or "No space" in err), err
    assert "move it away" not in err and "rollback" not in err
    # Room for about one part: the rest fail, each naming the file.
    filler.unlink()
    filler = _fill(small_disk, 400 << 10)
    code, stdout, err = run_cli(capsys, "sweep", tmp_path / "in", "--out", out, *small)
    assert code == 1 and "Traceback" not in err and "internal error" not in err, err
    assert "rollback" not in err and "move it away" not in err
    db = out / "results.sqlite"
    errors = [e for (e,) in rows(db, "SELECT error FROM parts WHERE status='error'")]
    errors += [ln for ln in err.splitlines() if ln.startswith("error: ")]
    assert errors and all(str(out) in e and ("No space" in e or "full" in e) for e in errors), \
        errors
    assert rows(db, "PRAGMA quick_check") == [("ok",)]
    done = rows(db, "SELECT COUNT(*) FROM parts WHERE status='done'")[0][0]
    assert done < 3  # the disk filled up mid-sweep
    # Room again: the rerun keeps what was finished and computes the rest.
    filler.unlink()
    code, stdout, err = run_cli(capsys, "sweep", tmp_path / "in", "--out", out, *small,
                                "--retry-errors")
    assert code == 0, stdout + err
    assert f"{3 - done} done, 0 failed, {done} skipped" in stdout
    assert tree(tmp_path / "in") == outside


# -- 6. the smaller ones --------------------------------------------------------------------


def _catches(pid: int, signum: int) -> bool:
    """Whether process ``pid`` has a handler for ``signum`` (its SigCgt mask)."""
    with contextlib.suppress(OSError):
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("SigCgt:"):
                    return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False


def test_ctrl_c_at_any_moment_of_the_start_is_one_line(tmp_path):
    """From the moment ``python -m wiregrasp_batch`` runs its own first line (it then catches
    SIGTERM, which Python alone does not), a Ctrl-C at any moment is one line and status 130:
    while the modules load, while the command runs, never swallowed."""
    stl = write_box(tmp_path)
    for delay in (0.0, 0.03, 0.1, 0.2, 0.3):
        proc = subprocess.Popen([sys.executable, "-m", "wiregrasp_batch", "plan", stl, "--out",
                                 str(tmp_path / "o")], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        while not _catches(proc.pid, signal.SIGTERM) and proc.poll() is None:
            time.sleep(0.001)
        time.sleep(delay)  # any moment will do: what is tested holds at every one
        running = proc.poll() is None
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert "Traceback" not in err and len(err.splitlines()) <= 1, (delay, err)
        if running:  # interrupted: never finished as if nothing happened
            assert proc.returncode == 130 and err.endswith(": interrupted\n"), (delay, err)


def test_report_notes_deleted_part_folders_and_a_read_only_out(tmp_path, capsys, swept):
    import shutil

    out = copy_of(tmp_path, swept[0])
    (name,) = os.listdir(out / "parts")
    shutil.rmtree(out / "parts" / name)
    code, _, err = run_cli(capsys, "report", out)
    assert code == 0, err
    index = (out / "report" / "index.html").read_text()
    assert f"the part folder parts/{name} is missing" in index
    ro = tmp_path / "ro"
    ro.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(ro)],
                      capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        shutil.copy(swept[0] / "results.sqlite", ro)
        subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        code, _, err = run_cli(capsys, "report", ro)
        assert code == 1 and err == f"error: {ro / 'report'}: Read-only file system\n", err
    finally:
        subprocess.run(["umount", "-l", str(ro)], capture_output=True)


# -- 7. one line for everything --------------------------------------------------------------


def test_bench_says_what_a_part_that_is_no_file_is(tmp_path, capsys):
    for part, message in (("/dev/zero", "is a character device, not a regular file"),
                          (tmp_path, "is a folder, not an STL file")):
        code, _, err = run_cli(capsys, "bench", "--parts", part, "--out", tmp_path / "b")
        assert assert_error_line(code, err, part) == message
    assert not (tmp_path / "b").exists()


def test_a_librarys_lines_and_warnings_end_in_one_line(tmp_path, capfd, monkeypatch):
    """A library's message of several lines (MuJoCo's compiler) is one line; NumPy's
    RuntimeWarnings and MuJoCo C's warnings, which each print lines of their own format
    (MuJoCo's on stdout), are counted and said in one line before the command's end."""
    import mujoco

    from wiregrasp_batch import commands

    stl = write_box(tmp_path)

    def compile_error(a, config):
        raise ValueError("Error: mesh 'x' not found in geom 0\nElement name '', id 0, line 1")

    monkeypatch.setattr(commands, "cmd_plan", compile_error)
    code, out, err = run_cli(capfd, "plan", stl, "--out", tmp_path / "o")
    assert code == 1 and len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {stl}: internal error: ValueError: Error: mesh 'x' not "
                          f"found in geom 0; Element name '', id 0, line 1 ")

    def warns(a, config):
        with np.errstate(over="warn"):
            np.float64(1e300) * np.float64(1e300)
        m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><freejoint/><geom "
                                           "size='.1'/></body></worldbody></mujoco>")
        d = mujoco.MjData(m)
        d.qvel[:] = 1e300
        mujoco.mj_step(m, d)
        print("planned")
        return 0

    monkeypatch.setattr(commands, "cmd_plan", warns)
    code, out, err = run_cli(capfd, "plan", stl, "--out", tmp_path / "o")
    assert code == 0 and out == "planned\n", out
    (line,) = err.splitlines()
    assert line.startswith(f"warning: {stl}: 2 warnings from the libraries (RuntimeWarning 1, "
                           f"MuJoCo 1); the first: RuntimeWarning: overflow"), line


def test_replays_lines_name_its_folder(tmp_path, capsys):
    code, _, err = run_cli(capsys, "replay", tmp_path, "--fps", "0")
    assert assert_error_line(code, err, tmp_path).startswith("--fps must be between")


def _blocked_writing(pid: int) -> bool:
    """Whether process ``pid`` waits to write into a full pipe."""
    with contextlib.suppress(OSError):
        with open(f"/proc/{pid}/wchan") as f:
            return "pipe_write" in f.read()
    return False


def test_a_signal_as_the_process_ends_still_gives_its_line_and_status(tmp_path):
    """A Ctrl-C or SIGTERM after the command finished, while the process ends (here: held
    where it writes its output, into a full pipe), is still one line and 130 or 143, never
    an exit 0 as if nothing had happened."""
    import fcntl

    stl = write_box(tmp_path)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # written at the end
    procs = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        r, w = os.pipe()
        fcntl.fcntl(w, 1031, 4096)  # F_SETPIPE_SZ: one page
        os.write(w, b"x" * fcntl.fcntl(w, 1032))  # full: the process's first write waits
        proc = subprocess.Popen([sys.executable, "-m", "wiregrasp_batch", "plan", stl, "--out",
                                 str(tmp_path / f"o{signum}"), "--units", "mm"], stdout=w,
                                stderr=subprocess.PIPE, text=True, env=env)
        os.close(w)
        procs[signum] = (proc, r)
    for signum, (proc, r) in procs.items():
        deadline = time.monotonic() + 120
        while not _blocked_writing(proc.pid):
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.01)
        proc.send_signal(signum)
        with os.fdopen(r, "rb") as f:
            printed = f.read()
        err = proc.stderr.read()
        proc.wait(timeout=60)
        what = "interrupted" if signum == signal.SIGINT else "terminated"
        assert (proc.returncode, err) == (128 + signum, f"error: {stl}: {what}\n"), err
        assert printed.startswith(b"x" * 4096)  # held at its output: the command had finished


# -- 8. replay reads results.json as hostile --------------------------------------------------


@pytest.fixture(scope="module")
def validated_run(tmp_path_factory):
    """`validate` of the box's three known grasps (short lifts on MuJoCo C): a folder replay
    reads."""
    import io

    from wiregrasp_batch.cli import main

    d = tmp_path_factory.mktemp("validated")
    stl = write_box(d)
    (d / "g.json").write_text(json.dumps(_hooks(*known_placements())))
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["validate", stl, "--grasps", str(d / "g.json"), "--out", str(d / "o"),
                     *RUN]) == 0
    return d / "o"


def _bad_results():
    """(name, change of results.json (or its whole text), what the line says)."""
    def combo(**kw):
        def change(doc):
            doc["combinations"][0].update(kw)
        return change

    def hook(**kw):
        def change(doc):
            doc["combinations"][1]["hooks"][2].update(kw)
        return change

    def escape(doc):
        doc["best"]["grasp"] = doc["combinations"][0]["grasp"] = "/../../escaped_by_replay"

    def setter(*keys, value):
        def change(doc):
            d = doc
            for k in keys[:-1]:
                d = d[k]
            d[keys[-1]] = value
        return change

    return [
        ("list", "[]", "not a results file of wiregrasp_batch: a JSON object expected, got a "
                       "list"),
        ("deep", "[" * 100000, "not valid JSON (nested too deeply)"),
        ("text", "hello", "not valid JSON (Expecting value: line 1 column 1 (char 0))"),
        ("no part", lambda doc: doc.pop("part"), "part: missing"),
        ("fifo", os.mkfifo, "is a FIFO (named pipe), not a regular file"),
        ("folder", os.mkdir, "is a folder, not a results file"),
        ("part", setter("part", value=7), "part: must be the STL file's name, got 7"),
        ("escape", escape, "best.grasp: must be a grasp number (an integer from 0 to "
                           "2147483647), got '/../../escaped_by_replay'"),
        ("float grasp", combo(grasp=1.5), "combinations[0].grasp: must be a grasp number (an "
                                          "integer from 0 to 2147483647), got 1.5"),
        ("negative", combo(grasp=-1), "combinations[0].grasp: must be a grasp number (an "
                                      "integer from 0 to 2147483647), got -1"),
        ("hooks string", combo(hooks="abc"), "combinations[0].hooks: must be a list of four "
                                             "hooks, got 'abc'"),
        ("three hooks", lambda doc: doc["combinations"][0]["hooks"].pop(),
         "combinations[0].hooks: must be a list of four hooks, got a list of 3"),
        ("nan hook", hook(x_m=float("nan")), "combinations[1].hooks[2].x_m: must be a finite "
                                             "number, got nan"),
        ("far hook", hook(y_m=1e300), "combinations[1].hooks[2].y_m: 1e+300 m from the part "
                                      "frame's origin, beyond the 1000 m of any hook"),
        ("bool yaw", hook(yaw_rad=True), "combinations[1].hooks[2].yaw_rad: must be a finite "
                                         "number, got True"),
        ("verdict", combo(verdict="boom"), "combinations[0].verdict: must be one of success, "
                                           "fall, tilt, unstable, got 'boom'"),
        ("t_fail", combo(t_fail_s="late"), "combinations[0].t_fail_s: must be a finite "
                                           "number or null, got 'late'"),
        ("combinations", setter("combinations", value={}), "combinations: must be a list, "
                                                           "got {}"),
        ("body", setter("body", value={"index": "x"}), "body.index: must be an integer of 0 "
                                                       "or more, got 'x'"),
        ("param type", setter("params", "sim", "lift_s", value="long"),
         "params.sim.lift_s: must be a number, got 'long'"),
        ("param range", setter("params", "sim", "lift_s", value=-1.0),
         "params: --lift-s must be between"),
    ]


@pytest.mark.parametrize("change, message", [pytest.param(c, m, id=n)
                                             for n, c, m in _bad_results()])
def test_replay_refuses_a_hostile_results_file_in_one_line_writing_nothing(
        validated_run, tmp_path, capsys, change, message):
    """results.json is checked, field by field as its schema has them, before replay uses
    any: a malformed one, a grasp number that is a path, hooks that are no numbers or lie
    1e300 m away, parameters of the wrong type each end in one line and exit 2, nothing
    written anywhere (no video, no temporary file, inside or outside the folder)."""
    run = tmp_path / "a" / "run"
    (run / "lift_grasp_").mkdir(parents=True)  # where a grasp "/../../x" would lead out
    doc = json.loads((validated_run / "results.json").read_text())
    if change in (os.mkfifo, os.mkdir):
        change(run / "results.json")
    else:
        if callable(change):
            change(doc)
        (run / "results.json").write_text(change if isinstance(change, str) else
                                          json.dumps(doc))
    before = tree(tmp_path)
    code, _, err = run_cli(capsys, "replay", run, "--seconds", "0.05")
    said = assert_error_line(code, err, run / "results.json")
    assert said.startswith(message), said
    assert tree(tmp_path) == before


def test_the_checks_refuse_what_the_schema_refuses(validated_run):
    """Where docs/schema/results.schema.json can say it, the schema refuses each hostile
    results.json too (the checks follow it); the others (NaN, 1e300 m, the parameters, which
    the schema leaves open) go beyond it. The run's own file passes both."""
    jsonschema = pytest.importorskip("jsonschema")
    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    with open(os.path.join(root, "docs", "schema", "results.schema.json")) as f:
        schema = json.load(f)
    from wiregrasp_batch.reporting.recorded import check_results

    good = json.loads((validated_run / "results.json").read_text())
    jsonschema.validate(good, schema)
    check_results(good)
    beyond = {"nan hook", "far hook", "param type", "param range"}
    for name, change, _ in _bad_results():
        if not callable(change) or change in (os.mkfifo, os.mkdir) or name in beyond:
            continue
        doc = json.loads(json.dumps(good))
        change(doc)
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(doc, schema)


def test_a_replayed_video_and_its_temporary_files_stay_in_the_folder(validated_run, tmp_path,
                                                                    capsys, monkeypatch):
    """replay's video goes to DIR/lift_grasp_N.mp4, the name made from a checked grasp
    number (``files.output_path``: a name of content, one folder down at most); its
    temporary files go to DIR itself, never to the system's temporary folder."""
    import shutil
    import tempfile

    from wiregrasp_batch.files import output_path

    pytest.importorskip("cv2")
    from wiregrasp_batch.reporting.replay import gl_available

    for name in ("../x.mp4", "/x.mp4", "..", "", "a\0b", "a/b"):
        with pytest.raises(ValueError):
            output_path(tmp_path, name)
    assert output_path(tmp_path, "lift_grasp_3.mp4") == str(tmp_path / "lift_grasp_3.mp4")
    if gl_available() is not None:
        pytest.skip(gl_available())
    run = tmp_path / "run"
    shutil.copytree(validated_run, run)
    systemp = tmp_path / "systemp"
    systemp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(systemp))
    made = []
    real = tempfile.mkdtemp

    def mkdtemp(*args, **kw):
        made.append(real(*args, **kw))
        return made[-1]

    monkeypatch.setattr(tempfile, "mkdtemp", mkdtemp)
    code, out, err = run_cli(capsys, "replay", run, "--grasp", "0", "--seconds", "0.1")
    assert code == 0, err
    assert (run / "lift_grasp_0.mp4").stat().st_size > 0
    assert made and all(os.path.dirname(m) == str(run) for m in made), made
    assert os.listdir(systemp) == [] and not any(os.path.exists(m) for m in made)


# -- 9. the store: hard links, foreign schema entries, a log deleted mid-sweep -----------------


def test_hard_links_at_the_store_and_its_journals_are_refused(tmp_path, capsys, swept):
    """A hard link at OUT/results.sqlite (to another sweep's store, or to an empty file
    outside OUT) or at its -wal, -shm or -journal file is refused like a symbolic link: the
    file it shares its data with is left byte for byte as it was."""
    import shutil

    (tmp_path / "in").mkdir()
    write_box(tmp_path / "in")
    other = tmp_path / "other.sqlite"
    shutil.copy(swept[0] / "results.sqlite", other)
    empty = tmp_path / "empty"
    empty.write_bytes(b"")
    precious = tmp_path / "precious"
    precious.write_text("precious\n")
    for k, (name, target) in enumerate((("results.sqlite", other), ("results.sqlite", empty),
                                        ("results.sqlite-wal", precious),
                                        ("results.sqlite-shm", precious),
                                        ("results.sqlite-journal", precious))):
        out = tmp_path / f"out{k}"
        out.mkdir()
        os.link(target, out / name)
        before = digest(target)
        for argv in (["sweep", tmp_path / "in", "--out", out, *FAST], ["report", out]):
            if argv[0] == "report" and name != "results.sqlite":
                continue
            code, _, err = run_cli(capsys, *argv)
            assert "has other hard links" in assert_error_line(code, err, out / name), argv
            assert digest(target) == before and not (out / "parts").exists()


def _entries_of_another_program(c) -> None:
    c.execute("CREATE TABLE t (x)")
    c.execute("CREATE VIEW v AS SELECT 1")


@pytest.mark.parametrize("what, make, said", [
    ("views only", lambda c: c.execute("CREATE VIEW v AS SELECT 1"),
     "a database of another program (views v)"),
    ("a parts table", lambda c: c.execute("CREATE TABLE parts (sha256, params_hash, status, x)"),
     "a database of another program (tables parts)"),
    ("our tables, no id", lambda c: c.executescript(__import__(
        "wiregrasp_batch.sweep.store", fromlist=["SCHEMA"]).SCHEMA),
     "a database of another program (tables combinations, part_paths, parts)"),
    ("a trigger", "trigger", "holds entries the store never made (trigger t_parts)"),
    ("an index", "index", "holds entries the store never made (index i_parts)"),
    ("a view", "view", "holds entries the store never made (view v_parts)"),
])
def test_a_database_with_any_entry_the_store_did_not_make_is_foreign(tmp_path, capsys, what,
                                                                      make, said):
    """Only the store's own application id (or an empty file) is a store, and only with the
    tables it made: a view, a trigger, an index of anyone else's, or another program's
    ``parts`` table, is refused untouched (read without a byte or a file written)."""
    from wiregrasp_batch.sweep.store import Store

    (tmp_path / "in").mkdir()
    write_box(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    db = out / "results.sqlite"
    if callable(make):
        with contextlib.closing(sqlite3.connect(db)) as c:
            make(c)
            c.commit()
    else:
        Store(str(db)).close()
        with contextlib.closing(sqlite3.connect(db)) as c:
            c.execute({"trigger": "CREATE TRIGGER t_parts AFTER INSERT ON parts BEGIN "
                                  "DELETE FROM part_paths; END",
                       "index": "CREATE INDEX i_parts ON parts (path)",
                       "view": "CREATE VIEW v_parts AS SELECT * FROM parts"}[make])
            c.commit()
    before = tree(out)
    for argv in (["sweep", tmp_path / "in", "--out", out, *FAST], ["report", out]):
        code, _, err = run_cli(capsys, *argv)
        assert said in assert_error_line(code, err, db), err
        assert tree(out) == {**before, **{k: v for k, v in tree(out).items()
                                          if k.endswith(".sweep.lock")}}


def test_a_refused_wal_database_gets_no_file_beside_it(tmp_path, capsys):
    """Another program's database in WAL mode, its log still pending (that program is
    running, or was killed): refused with nothing made beside it, no -shm, and its files
    byte for byte as they were."""
    import shutil

    (tmp_path / "in").mkdir()
    write_box(tmp_path / "in")
    live = tmp_path / "live.sqlite"
    c = sqlite3.connect(live)
    c.execute("PRAGMA journal_mode=WAL")
    c.execute("PRAGMA wal_autocheckpoint=0")
    c.execute("CREATE TABLE users (name)")
    c.execute("INSERT INTO users VALUES ('ada')")
    c.commit()
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(live, out / "results.sqlite")
    shutil.copy(str(live) + "-wal", out / "results.sqlite-wal")
    c.close()
    before = tree(out)
    code, _, err = run_cli(capsys, "sweep", tmp_path / "in", "--out", out, *FAST)
    assert "a database of another program" in assert_error_line(code, err,
                                                                out / "results.sqlite")
    assert sorted(os.listdir(out)) == [".sweep.lock", "results.sqlite", "results.sqlite-wal"]
    assert {k: v for k, v in tree(out).items() if not k.endswith(".lock")} == before


def test_a_damaged_store_is_said_in_one_line(tmp_path, capsys):
    """SQLite's integrity check says what is damaged in several lines: one line here."""
    from wiregrasp_batch.sweep.store import Store

    db = tmp_path / "results.sqlite"
    Store(str(db)).close()
    with contextlib.closing(sqlite3.connect(db)) as c:  # 200 parts, in one transaction
        c.executemany("INSERT INTO parts (sha256, params_hash, path, status, n_combinations) "
                      "VALUES (?, 'p', ?, 'done', 0)",
                      [(f"{k:064d}", f"/{k}.stl") for k in range(200)])
        c.commit()
    with open(db, "r+b") as f:  # a leaf page of parts' header: its free space past the end
        f.seek(8 * 4096)
        f.write(b"\x0d\x00\x00\x00\x05\x00\x10")
    with contextlib.closing(sqlite3.connect(db)) as c:
        assert "\n" in c.execute("PRAGMA quick_check").fetchone()[0]  # SQLite's own: 2 lines
    code, _, err = run_cli(capsys, "report", tmp_path)
    assert "the database is damaged (*** in database main ***; Page 9" in assert_error_line(
        code, err, db), err


def test_journal_links_planted_while_the_store_is_open_are_not_followed(tmp_path):
    """The store's rollback journal is made for each part's transaction: a symbolic link
    planted there meanwhile makes that write fail (SQLite never opens a journal through a
    link), a hard link is never written through; every part stored before is kept."""
    from wiregrasp_batch.errors import OutputError
    from wiregrasp_batch.sweep.store import Store

    victim = tmp_path / "victim"
    victim.write_text("precious\n" * 100)
    store = Store(str(tmp_path / "results.sqlite"))

    def part(k):
        return {"sha256": f"{k:064d}", "params_hash": "p", "path": f"/{k}.stl",
                "status": "done", "n_combinations": 0}

    store.write_part(part(0))
    journal = tmp_path / "results.sqlite-journal"
    journal.symlink_to(victim)
    with pytest.raises(OutputError):
        store.write_part(part(1))
    journal.unlink()
    os.link(victim, journal)
    store.write_part(part(2))
    assert victim.read_text() == "precious\n" * 100
    assert [p["sha256"] for p in store.parts()] == [f"{k:064d}" for k in (0, 2)]
    store.close()


# -- 10. folders walked by their descriptors ----------------------------------------------------


def test_a_folder_swapped_for_a_link_while_it_is_made_is_never_followed(tmp_path, monkeypatch):
    """make_dir walks OUT's folders by their descriptors (each opened without following a
    link, the next made inside it): a folder replaced by a link to elsewhere between two
    steps (after it was checked, before its sub-folder is made) leads nothing outside, and
    the walk says the folder changed."""
    from wiregrasp_batch.errors import InputError
    from wiregrasp_batch.files import make_dir

    base, outside = tmp_path / "out", tmp_path / "outside"
    outside.mkdir()
    real_mkdir = os.mkdir
    swapped = []

    def mkdir(path, *args, **kw):
        if os.fspath(path).endswith("b") and not swapped:  # "a" made and checked: swap it
            os.rename(base / "a", base / "a_moved")
            (base / "a").symlink_to(outside)
            swapped.append(True)
        return real_mkdir(path, *args, **kw)

    monkeypatch.setattr(os, "mkdir", mkdir)
    with pytest.raises(InputError) as e:
        make_dir(base / "a" / "b" / "c", base)
    monkeypatch.undo()
    assert swapped and os.listdir(outside) == []
    assert e.value.path == str(base / "a") and "symbolic link" in e.value.message


def test_a_bad_ray_address_is_one_line_before_out_is_made(tmp_path, capsys):
    """--ray's address is checked before OUT is made or a file read: its form (auto,
    HOST:PORT, ray://HOST:PORT) and that something answers there, in one line, exit 2."""
    (tmp_path / "in").mkdir()
    write_box(tmp_path / "in")
    out = tmp_path / "out"
    for address, said in (("nonsense", "--ray nonsense: not an address (auto, HOST:PORT or "
                                       "ray://HOST:PORT)"),
                          ("127.0.0.1:99999", "--ray 127.0.0.1:99999: not an address"),
                          ("127.0.0.1:1", "--ray 127.0.0.1:1: nothing answers there")):
        code, _, err = run_cli(capsys, "sweep", tmp_path / "in", "--out", out, *FAST, "--ray",
                               address)
        assert assert_error_line(code, err, out).startswith(said), err
        assert not out.exists()


# -- 11. a memory cap ---------------------------------------------------------------------


def test_a_part_over_the_memory_cap_is_refused_with_the_estimate_before_the_work(tmp_path,
                                                                                 capsys):
    """Planning memory is estimated from the triangles (a binary STL's header: before the
    file is read) and then the shells (before the work on them) and refused over
    --max-triangles in one line that says the estimate: here with the cap lowered to the
    box's size, as a 5-million-triangle file meets the default."""
    from wiregrasp_batch.planning.budget import mesh_bytes, planning_bytes

    assert planning_bytes(5_000_000) > 5e9 > planning_bytes(2_000_000)  # the default's reach
    assert mesh_bytes(100, 10) > mesh_bytes(100, 1) > mesh_bytes(99, 1)
    stl = write_box(tmp_path)  # 12 triangles in 1 shell
    for argv in (["plan", stl], ["run", stl, *RUN], ["sweep", tmp_path, *FAST]):
        out = tmp_path / f"o_{argv[0]}"
        code, _, err = run_cli(capsys, *argv, "--out", out, "--max-triangles", "11")
        if argv[0] == "sweep":  # the part's error row; the line counts it
            assert code == 1 and "Traceback" not in err, err
            (said,), = rows(out / "results.sqlite", "SELECT error FROM parts")
        else:
            said = assert_error_line(code, err, stl)
            assert not out.exists()
        assert said == ("12 triangles: planning would take about 300 MB of memory, 16 kB of "
                        "it for the mesh (1 kB a triangle, 4 kB a shell), more than the 15 kB "
                        "of --max-triangles 11; raise it where the memory is there, or "
                        "simplify the mesh"), said
    many = shapes.write_binary_stl(tmp_path / "many.stl", np.concatenate(
        [shapes.box((40 * k, 0), (10, 10, 5)) for k in range(40)]))  # 480 triangles, 40 shells
    code, _, err = run_cli(capsys, "plan", many, "--out", tmp_path / "m", "--max-triangles",
                           "500")
    assert assert_error_line(code, err, many).startswith(
        "480 triangles in 40 shells: planning would take about 301 MB of memory, 640 kB of it "
        "for the mesh"), err
    code, _, err = run_cli(capsys, "plan", many, "--out", tmp_path / "m", "--max-triangles",
                           "700", "--units", "mm")
    assert code == 0, err
