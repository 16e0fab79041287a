"""Overnight sweeps: many STL files, resumable, isolated, pipelined.

The driver process alone writes SQLite (``store.py``), one transaction per part. CPU workers
(local processes, or Ray tasks) plan and decompose the next parts while the driver validates
the current one on the GPU (or Warp's CPU device). A failure in one part becomes that part's
error row; the sweep goes on. Rerunning the same command skips parts already done with the same
parameters (content sha256 + params hash). A file of several bodies gives one part per body,
keyed by the body's own mesh hash, so identical copies (in one file or many) are computed once;
a part without a valid quadruple is done, with no combination and the reason in its row.
Progress goes to an optional ``progress`` callback ('part' events), never to the terminal. A
file that cannot be read is an error row too, counted as failed.

Content addressing holds end to end: a worker reads its file once and checks that what it read
hashes to the job's key; a file changed since the driver hashed it has its parts found again
from its new content (``MAX_CHANGES`` times, then an error row keyed by its path), so no row,
folder or result ever carries a hash of content that was not the one computed. Every folder a
sweep makes in OUT refuses a planted link (``files.make_dir``), the lock file is never opened
through one (``files.open_lock``), and a store that cannot be written (a full disk) stops the
sweep with an ``OutputError``, every part stored before kept.

A sweep holds an exclusive lock on its OUT folder, and opens its store (which checks the file)
before it reads any input. Workers ignore Ctrl-C and die with the driver however it dies
(``children.die_with_parent``); a driver stopped by Ctrl-C, SIGTERM or an error kills them on
its way out, so no process goes on computing for nobody.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import fnmatch
import glob
import hashlib
import json
import logging
import multiprocessing
import os
import re
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field

from wiregrasp_batch.errors import InputError, OutputError
from wiregrasp_batch.files import make_dir, open_lock
from wiregrasp_batch.params import Config
from wiregrasp_batch.planning.loading import file_sha256
from wiregrasp_batch.progress import emit
from wiregrasp_batch.sweep.store import Store, as_text, now

log = logging.getLogger(__name__)


def find_stl_files(inputs) -> list:
    """STL files under folders (recursively) or matching globs; case-insensitive extension.

    Folders are walked and ``**`` is matched without following links to folders, so a link
    loop cannot make the walk endless and no link leads the walk out of an input folder. A
    link to a file outside the folder it was found in is returned with that problem; a
    dangling link is returned as a file (reading it then says so).

    Returns
    -------
    list of (str, str or None)
        Sorted absolute paths, each with the problem that keeps it from being read (None for
        none).

    Raises
    ------
    FileNotFoundError
        An input that matches nothing (a glob) or does not exist.
    """
    found = {}
    for item in inputs:
        for path, root in _expand(item):
            if os.path.isdir(path) and (root is None or not os.path.islink(path)):
                found.update(_walk(path))
            elif root is None or not os.path.isdir(path):
                found[os.path.abspath(path)] = None if root is None else _outside(path, root)
    return sorted(found.items())


def _expand(item: str) -> list:
    """(path, root) pairs of one input: itself (root None), or a glob's matches with the
    folder the glob starts from."""
    if not glob.has_magic(item):
        if not os.path.lexists(item):
            raise FileNotFoundError(item)
        return [(item, None)]
    root, pattern = _split_glob(item)
    matches = [(m, root) for m in _glob_without_links(root, pattern)]
    if not matches:
        raise FileNotFoundError(item)
    return matches


def _split_glob(item: str):
    """(root folder, pattern components): the leading components without magic, the rest."""
    parts = item.split(os.sep)
    k = next(i for i, p in enumerate(parts) if glob.has_magic(p))
    root = os.sep.join(parts[:k]) or (os.sep if item.startswith(os.sep) else os.curdir)
    return root, [p for p in parts[k:] if p]


def _glob_without_links(root: str, pattern: list) -> list:
    """Paths under ``root`` matching ``pattern`` (components; ``**``: any number of folders),
    found without entering linked folders; hidden names match only patterns that say so."""
    depth = None if "**" in pattern else len(pattern)
    out = []
    for dirpath, dirs, files in os.walk(root):
        rel = os.path.relpath(dirpath, root)
        prefix = [] if rel == os.curdir else rel.split(os.sep)
        for name in dirs + files:
            if _matches(prefix + [name], pattern):
                out.append(os.path.join(dirpath, name))
        if depth is not None and len(prefix) + 1 >= depth:
            dirs.clear()  # deeper folders cannot match
    return out


def _matches(parts: list, pattern: list) -> bool:
    if not pattern:
        return not parts
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_matches(parts[i:], rest) for i in range(len(parts) + 1)
                   if not any(p.startswith(".") for p in parts[:i]))
    return (bool(parts) and (head.startswith(".") or not parts[0].startswith("."))
            and fnmatch.fnmatchcase(parts[0], head) and _matches(parts[1:], rest))


def _walk(folder: str) -> dict:
    """Every ``*.stl`` under ``folder`` (any case; links to folders not followed)."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            if f.lower().endswith(".stl"):
                p = os.path.join(root, f)
                out[os.path.abspath(p)] = _outside(p, folder)
    return out


def _outside(path: str, folder: str):
    """The problem of a link that leads out of ``folder``, or None."""
    if not os.path.islink(path) or not os.path.exists(path):
        return None  # a plain file, or a dangling link / loop that reading reports
    target = os.path.realpath(path)
    base = os.path.realpath(folder)
    if os.path.commonpath([target, base]) == base:
        return None
    return f"symbolic link to {target}, outside the input folder {folder}: not followed"


def part_dir(out: str, sha256: str, path: str, params_hash: str,
             body: int | None = None) -> str:
    """A part's result folder: ``out/parts/<name>-<sha256[:10]>-<params_hash[:8]>`` (the name
    with ``_body_K`` for a body of the file), made of ``[A-Za-z0-9._-]`` only (other characters
    become ``_``), so that every parameter set of every part has its own folder and no file
    name can lead elsewhere."""
    stem = os.path.splitext(os.path.basename(path))[0]
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", stem).lstrip(".")[:40] or "part"
    if body is not None:
        stem += f"_body_{body}"
    return os.path.join(out, "parts", f"{stem}-{sha256[:10]}-{params_hash[:8]}")


@dataclass
class Job:
    """One part to compute: its file, hash, result folder (absolute) and history."""

    path: str
    sha256: str
    out_dir: str
    started_at: str = ""
    crashes: int = 0
    body: int | None = None  # the body of the file (None: the whole file)
    copies: int = 1  # bodies with this mesh hash found in the sweep's files
    also: list = field(default_factory=list)  # the other bodies computed by this job
    changes: int = 0  # times the file was found changed and its parts found again


MAX_CHANGES = 2
"""A file found changed this many times while the sweep ran is an error row (it is still being
written); before, its parts are found again from what it holds then."""


class FileChangedError(Exception):
    """The file no longer holds the content a job was made for (it changed since the sweep
    hashed it)."""


def _body_of(path: str, config: Config, body: int | None, sha256: str):
    """The part a job plans, read once: the whole file (its content hash must be ``sha256``;
    a file of one body as ``split_bodies`` makes it, its crossing shells joined) or body
    ``body`` of it (its mesh hash must be ``sha256``).

    Raises
    ------
    FileChangedError
        The file holds other content than the job was made for.
    """
    from wiregrasp_batch.pipeline import split_bodies

    bodies = split_bodies(path, config)
    if body is None:
        if bodies[0].file_sha256 != sha256:
            raise FileChangedError(path)
        # several bodies for a whole-file job (none is made so): ``prepare`` takes it whole
        return bodies[0] if len(bodies) == 1 else None
    if body >= len(bodies) or bodies[body].sha256 != sha256:
        raise FileChangedError(path)
    return bodies[body]


def describe(e: BaseException, path: str | None = None) -> str:
    """A part's error message: an input's own words (with the file they are about, where that
    is not the part's file ``path``), a file that could not be read or written named with the
    system's reason, else the exception's type and text."""
    if isinstance(e, InputError):
        return e.message if e.path == path else f"{as_text(e.path)}: {e.message}"
    if isinstance(e, OutputError):
        return f"{as_text(e.path)}: {e.message}"
    if isinstance(e, OSError) and e.filename:
        return f"{as_text(os.fsdecode(e.filename))}: {e.strerror}"
    return f"{type(e).__name__}: {e}"


def prepare_part(path: str, config: Config, cache_dir, out_dir: str, body: int | None = None,
                 sha256: str | None = None) -> dict:
    """Plan (writing plan.json) and decompose one part, the whole file or body ``body`` of it
    (runs in a worker). The file is read once; what it holds must hash to ``sha256``, else the
    result is ``{"error": ..., "changed": True}`` and nothing is written. Never raises: returns
    ``{"error": None, "prepared": Prepared}`` or ``{"error": message}``."""
    try:
        import dataclasses

        from wiregrasp_batch.pipeline import prepare
        from wiregrasp_batch.reporting.results import write_plan

        def on_plan(b, plan):
            write_plan(out_dir, plan, path, b.file_sha256, config.to_dict(), b)

        t0 = time.perf_counter()
        part = _body_of(path, config, body, sha256)
        make_dir(out_dir, os.path.dirname(os.path.dirname(out_dir)))  # OUT/parts/<name>
        prep = prepare(path, config, cache_dir=cache_dir, on_plan=on_plan, body=part)
        # the plan's bitmaps stay in the worker: the driver needs only what it validates
        no_grasp = None if prep.plan.no_grasp is None else prep.plan.no_grasp.message
        return {"error": None, "prepared": dataclasses.replace(prep, plan=None),
                "no_grasp_reason": no_grasp, "prepare_s": time.perf_counter() - t0}
    except FileChangedError:
        return {"error": "the file changed while the sweep ran", "changed": True}
    except Exception as e:  # isolation: every failure becomes this part's error row
        log.debug("prepare failed for %s\n%s", path, traceback.format_exc())
        return {"error": describe(e, path)}


def validate_prepared(prep: dict, config: Config, out_dir: str, path: str, sha256: str,
                      params_hash: str, started_at: str):
    """Validate and rank a prepared part; returns (parts row, combination rows). May raise."""
    import json

    from wiregrasp_batch.pipeline import rank, validate
    from wiregrasp_batch.reporting.results import (
        no_grasp_summary,
        validation_summary,
        write_validation,
    )

    t0 = time.perf_counter()
    p = prep["prepared"]
    val = None if p.n_grasps == 0 else validate(p, config)
    ranking = None if val is None else rank(p, val, config)
    wall = time.perf_counter() - t0 + prep.get("prepare_s", 0.0)
    if val is None:  # no valid quadruple: a finished part with none to validate
        summary = no_grasp_summary(p, wall, config, prep["no_grasp_reason"])
    else:
        summary = validation_summary(val, p, wall, config, ranking)
    body = p.body
    file_sha = sha256 if body is None else body.file_sha256
    doc = write_validation(out_dir, val, summary, config, p, path, file_sha, body, ranking)
    best = doc["best"]
    row = {"sha256": sha256, "params_hash": params_hash, "path": path, "status": "done",
           "body": body.name if body is not None and body.index is not None else None,
           "no_grasp_reason": summary["no_grasp_reason"],
           "error": None, "n_candidates": summary["n_candidates"],
           "n_combinations": summary["n_combinations"], "n_success": summary["n_success"],
           "n_fall": summary["n_fall"], "n_tilt": summary["n_tilt"],
           "n_unstable": summary["n_unstable"], "success_rate": summary["success_rate"],
           "backend": summary["backend"], "device": summary["device"], "wall_s": wall,
           "started_at": started_at, "finished_at": now(), "out_dir": out_dir,
           "summary_json": json.dumps(summary),
           "best_grasp": None if best is None else best["grasp"],
           "best_p_lower": None if best is None else best["p_lower"],
           "robust": None if best is None or best["robust"] is None else int(best["robust"])}
    return row, doc["combinations"]


def error_row(job: Job, params_hash: str, message: str) -> dict:
    return {"sha256": job.sha256, "params_hash": params_hash, "path": job.path,
            "body": None if job.body is None else f"body_{job.body}",
            "status": "error", "error": message, "started_at": job.started_at or now(),
            "finished_at": now(), "out_dir": job.out_dir or None}


def path_key(path: str) -> str:
    """The key of a file's row when its content is unknown (it cannot be read, or it kept
    changing): sha256 of its path, never a content hash."""
    return hashlib.sha256(os.fsencode(path)).hexdigest()


def run_part_remote(path, sha256, out_dir, config: Config, cache_dir, params_hash, started_at,
                    body=None):
    """Prepare + validate one part in one task (the Ray path). Never raises. Returns (row,
    combinations), or (None, []) when the file changed (its parts are to be found again)."""
    job = Job(path, sha256, out_dir, started_at, body=body)
    prep = prepare_part(path, config, cache_dir, out_dir, body, sha256)
    if prep.get("changed"):
        return None, []
    if prep["error"]:
        return error_row(job, params_hash, prep["error"]), []
    try:
        return validate_prepared(prep, config, out_dir, path, sha256, params_hash, started_at)
    except Exception as e:
        return error_row(job, params_hash, describe(e, path)), []


def _file_parts(path: str, sha: str, config: Config, store: Store, params_hash: str) -> list:
    """(sha256, body index or None, the body's own index or None) of each part of a file: the
    whole file when it is done already (one body), is one body, or cannot be split (its error
    then comes from the worker). A copy of an earlier body of the file (turned or not) is
    that body's part. The hashes are those of what was read here (the file may have changed
    since ``sha``)."""
    if config.plan.bodies == "merged" or store.status(sha, params_hash) == "done":
        return [(sha, None, None)]
    from wiregrasp_batch.pipeline import split_bodies

    try:
        bodies = split_bodies(path, config)
    except Exception:  # a bad file: the worker makes its error row
        return [(sha, None, None)]
    if len(bodies) == 1:
        return [(bodies[0].file_sha256, None, None)]
    first = [b if b.copy_of is None else bodies[b.copy_of] for b in bodies]
    return [(f.sha256, f.index, b.index) for f, b in zip(first, bodies, strict=True)]


def _status_line(row: dict, done: int, total: int) -> str:
    name = as_text(os.path.basename(row["path"])) + (f" {row['body']}" if row.get("body")
                                                      else "")
    if row["status"] != "done":
        return f"[{done}/{total}] {name}: error: {row['error']}"
    if row.get("no_grasp_reason"):
        return f"[{done}/{total}] {name}: no grasp: {row['no_grasp_reason']}"
    return (f"[{done}/{total}] {name}: {row['n_combinations']} combinations, "
            f"{row['n_success']} success")


LOCK_NAME = ".sweep.lock"
"""The file in OUT that a running sweep holds an exclusive ``flock`` on."""


@contextlib.contextmanager
def sweep_lock(out: str, wait: bool = False):
    """Hold the exclusive lock of the sweep folder ``out`` for the ``with`` block.

    Parameters
    ----------
    out : str
        The sweep folder (exists).
    wait : bool
        Wait for another sweep's lock to go, instead of refusing.

    Raises
    ------
    InputError
        Another sweep holds the lock (and not ``wait``), or the lock file cannot be made or is
        a link, or not a plain file (``files.open_lock``: never opened through a link).
    """
    import fcntl

    fd = open_lock(os.path.join(out, LOCK_NAME))
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip()
            holder = f" (pid {holder})" if holder.isdigit() else ""
            if not wait:
                raise InputError(out, f"another sweep{holder} is writing into this folder; let "
                                      f"it finish, or pass --wait to wait for it") from None
            log.warning("waiting for the sweep%s that is writing into this folder", holder)
            fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as e:  # a full disk
            raise OutputError(os.path.join(out, LOCK_NAME), f"cannot write ({e.strerror})"
                              ) from None
        yield
    finally:
        os.close(fd)  # releases the lock


def run_sweep(inputs, out: str, config: Config, cache_dir=None, workers: int | None = None,
              retry_errors: bool = False, ray_address: str | None = None,
              progress=None, wait: bool = False) -> dict:
    """Run a sweep; returns {'done': n, 'failed': n, 'skipped': n, 'rows': [...]}.

    ``progress``: told after each part ('part' events of ``wiregrasp_batch.progress``); each
    part's outcome is also logged at INFO level. Lists the inputs first (reading none of them:
    no STL file found, nothing is made, not even OUT), then holds ``out``'s lock throughout
    (:func:`sweep_lock`; ``wait``: wait for it) and checks the store before reading any input.
    ``failed`` counts every part that did not finish in this run, files that could not be read
    included.

    Raises
    ------
    OutputError
        The store could not be written (a full disk): the sweep stops, what it stored before
        is kept.
    """
    files = find_stl_files(inputs)
    if not files:
        return {"done": 0, "failed": 0, "skipped": 0, "skipped_errors": 0, "rows": [],
                "files": 0}
    os.makedirs(out, exist_ok=True)
    with sweep_lock(out, wait):
        store = Store(os.path.join(out, "results.sqlite"))
        try:
            return _sweep(store, files, out, config, cache_dir, workers, retry_errors,
                          ray_address, progress)
        finally:
            store.close()


@dataclass
class _Work:
    """What a sweep has to do: the jobs, every part seen (sha256 -> Job), the error rows of
    the files that cannot be read, and the parts skipped (of them earlier failures)."""

    jobs: list = field(default_factory=list)
    seen: dict = field(default_factory=dict)
    unreadable: list = field(default_factory=list)
    skipped: int = 0
    skipped_errors: int = 0


class _Sink:
    """Where the sweep's outcomes go: each part's row into the store, the rows of this run,
    the progress; and the parts of a file that changed, found again.

    ``record(row, combos)`` stores one part; ``again(job)`` returns the jobs of the file a
    worker found changed (recording an error row instead once it changed ``MAX_CHANGES``
    times)."""

    def __init__(self, store, work: _Work, out: str, config: Config, retry_errors: bool,
                 progress):
        self.store, self.work, self.config, self.progress = store, work, config, progress
        self.out = os.path.abspath(out)
        self.params_hash = config.params_hash()
        self.retry_errors = retry_errors
        self.rows = []
        self.total = [len(work.jobs) + len(work.unreadable)]  # grows when a file changed

    def record(self, row: dict, combos=()) -> None:
        # stored relative to OUT, so that OUT can move and ``report OUT`` works from anywhere
        row = {**row, "out_dir": os.path.relpath(row["out_dir"], self.out)
               if row.get("out_dir") else None}
        job = self.work.seen.get(row["sha256"])
        if job is not None and job.also and row.get("summary_json"):
            # the bodies whose results are this row's: copies in its file, equal bodies elsewhere
            row["summary_json"] = json.dumps({**json.loads(row["summary_json"]),
                                              "copies": job.copies, "copy_bodies": job.also})
        key = path_key(row["path"])
        stale = [] if row["sha256"] == key else [(key, row["params_hash"])]
        self.store.write_part(row, combos, replaces=stale)
        row["copies"] = job.copies if job is not None else 1
        self.rows.append(row)
        log.info("%s", _status_line(row, len(self.rows), self.total[0]))
        emit(self.progress, "part", len(self.rows), self.total[0],
             label=as_text(os.path.basename(row["path"])))

    def again(self, job: Job) -> list:
        self.store.forget_path(job.sha256, job.path)
        self.total[0] -= 1
        if job.changes + 1 >= MAX_CHANGES:
            self.total[0] += 1
            self.record(error_row(Job(job.path, path_key(job.path), "", job.started_at),
                                  self.params_hash,
                                  f"the file changed {MAX_CHANGES} times while the sweep ran "
                                  f"(still being written?); rerun the sweep once it is "
                                  f"complete"))
            return []
        n_jobs, n_bad = len(self.work.jobs), len(self.work.unreadable)
        log.info("%s changed while the sweep ran: its parts are found again",
                 as_text(job.path))
        _add_file(self.work, job.path, None, self.store, self.config, self.params_hash,
                  self.out, self.retry_errors, changes=job.changes + 1)
        new, bad = self.work.jobs[n_jobs:], self.work.unreadable[n_bad:]
        self.total[0] += len(new) + len(bad)
        for row in bad:
            self.record(row)
        return new


def _sweep(store, files, out, config, cache_dir, workers, retry_errors, ray_address,
           progress) -> dict:
    params_hash = config.params_hash()
    work = _Work()
    for path, problem in files:
        _add_file(work, path, problem, store, config, params_hash, out, retry_errors)
    sink = _Sink(store, work, out, config, retry_errors, progress)
    emit(progress, "part", 0, sink.total[0])
    for row in work.unreadable:
        sink.record(row)
    if ray_address is not None:
        _run_ray(work.jobs, config, cache_dir, params_hash, ray_address, sink)
    else:
        _run_local(work.jobs, config, cache_dir, params_hash, workers, sink)
    rows = sink.rows
    return {"done": sum(r["status"] == "done" for r in rows),
            "failed": sum(r["status"] == "error" for r in rows), "skipped": work.skipped,
            "skipped_errors": work.skipped_errors,
            "rows": rows, "files": len(files)}


def _add_file(work: _Work, path, problem, store, config, params_hash, out, retry_errors,
              changes: int = 0):
    """The parts of one file to compute (one per content not done yet), or its error row when
    it cannot be read. ``changes``: times the file was found changed before (its parts found
    again: those seen already are not counted as copies)."""
    try:
        if problem:
            raise InputError(path, problem)
        file_sha = file_sha256(path)
    except InputError as e:
        work.unreadable.append(error_row(Job(path, path_key(path), ""), params_hash,
                                         e.message))
        return
    for sha, body, own in _file_parts(path, file_sha, config, store, params_hash):
        store.add_path(sha, path)
        if sha in work.seen:  # same content: computed once
            if changes == 0:  # a file found again was counted the first time
                work.seen[sha].copies += 1
                work.seen[sha].also.append({"path": as_text(path),
                                            "body": None if own is None else f"body_{own}"})
            continue
        status = store.status(sha, params_hash)
        if status == "done" or (status == "error" and not retry_errors):
            work.seen[sha] = Job(path, sha, "")
            work.skipped += 1
            work.skipped_errors += status == "error"
            continue
        work.seen[sha] = Job(path, sha, part_dir(os.path.abspath(out), sha, path, params_hash,
                                                 body), body=body, changes=changes)
        work.jobs.append(work.seen[sha])


def _worker_init(parent_pid: int) -> None:
    """Runs first in every worker: ignore Ctrl-C (the driver takes the workers down), take
    SIGTERM again (blocked while the driver started it) and die with the driver, however it
    dies."""
    from wiregrasp_batch.children import die_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
    die_with_parent(parent_pid)


@contextlib.contextmanager
def _signals_blocked():
    """SIGINT and SIGTERM blocked in the calling thread for the block, which starts worker
    processes: a signal then never lands in the middle of starting one (leaving the pool half
    made, or a worker printing a traceback); the driver gets it when the block ends. Processes
    started in it inherit the mask: a Ctrl-C in the terminal reaches the driver alone."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


QUIET_TRACKER = "ignore:resource_tracker:UserWarning"
"""A warning filter for multiprocessing's resource tracker: when the driver is killed
(SIGKILL) the tracker removes the pool's semaphores and warns that they "leaked", which says
nothing the user can act on. It is passed to the tracker on its command line (``-W``), which
multiprocessing builds from ``sys.warnoptions`` when it starts it."""


def _new_pool(workers: int):
    if QUIET_TRACKER not in sys.warnoptions:
        sys.warnoptions.append(QUIET_TRACKER)
    ctx = multiprocessing.get_context("spawn")  # never fork a process that holds CUDA
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                  initargs=(os.getpid(),))


def _kill_pool(pool) -> None:
    """Kill the pool's workers now (not after their current part), then shut it down."""
    kill = getattr(pool, "kill_workers", None)  # Python 3.14
    if kill is not None:
        kill()
    else:  # ProcessPoolExecutor._processes: {pid: Process}, the same from 3.8 to 3.13
        procs = list((getattr(pool, "_processes", None) or {}).values())
        for p in procs:
            with contextlib.suppress(Exception):
                p.kill()
        for p in procs:
            with contextlib.suppress(Exception):
                p.join(timeout=10)
    pool.shutdown(wait=True, cancel_futures=True)


def _run_local(jobs, config, cache_dir, params_hash, workers, sink):
    """Workers prepare ahead (bounded look-ahead); the driver validates in completion order.
    Whatever ends the driver early (Ctrl-C, SIGTERM, an error) kills the workers first."""
    workers = workers or max(1, (os.cpu_count() or 2) - 1)
    pending = list(jobs)
    inflight = {}
    pool = _new_pool(workers)
    try:
        while pending or inflight:
            refused = _submit(pool, pending, inflight, workers + 1, config, cache_dir)
            done = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)[0] if inflight else ()
            if _finish(done, inflight, pending, config, params_hash, sink) or refused:
                for job in list(inflight.values()):  # a worker died: rerun what was in flight
                    job.crashes += 1
                    pending.insert(0, job)
                inflight.clear()
                _kill_pool(pool)
                pool = _new_pool(workers)
    except BaseException:
        _kill_pool(pool)
        raise
    pool.shutdown(wait=True)


def _submit(pool, pending, inflight, limit: int, config, cache_dir) -> bool:
    """Submit pending jobs until ``limit`` are in flight; returns True if the pool refused one
    (a worker died since the last look: the pool is broken)."""
    while pending and len(inflight) < limit:
        job = pending[0]
        job.started_at = job.started_at or now()
        try:
            with _signals_blocked():  # submit may start a worker process
                fut = pool.submit(prepare_part, job.path, config, cache_dir, job.out_dir,
                                  job.body, job.sha256)
        except cf.process.BrokenProcessPool:
            return True
        inflight[fut] = pending.pop(0)
    return False


def _finish(done, inflight, pending, config, params_hash, sink) -> bool:
    """Validate and record the prepared parts ``done``; returns whether a worker died (its
    part is retried once, then recorded as failed). The parts of a file found changed are
    found again and queued."""
    broken = False
    for fut in done:
        job = inflight.pop(fut)
        try:
            prep = fut.result()
        except cf.process.BrokenProcessPool:
            broken = True
            job.crashes += 1
            if job.crashes >= 2:
                sink.record(error_row(job, params_hash, "worker process died while preparing "
                                                        "this part"))
            else:
                pending.insert(0, job)
            continue
        if prep.get("changed"):
            pending[:0] = sink.again(job)
            continue
        _validate_and_record(job, prep, config, params_hash, sink)
    return broken


def _validate_and_record(job, prep, config, params_hash, sink):
    if prep["error"]:
        sink.record(error_row(job, params_hash, prep["error"]))
        return
    try:
        row, combos = validate_prepared(prep, config, job.out_dir, job.path, job.sha256,
                                        params_hash, job.started_at)
    except Exception as e:  # isolation: a simulation failure is this part's error
        log.debug("validation failed for %s\n%s", job.path, traceback.format_exc())
        sink.record(error_row(job, params_hash, describe(e, job.path)))
        return
    sink.record(row, combos)


def _run_ray(jobs, config, cache_dir, params_hash, address, sink):
    """One Ray task per part (one GPU each where the cluster has GPUs)."""
    import ray

    if not ray.is_initialized():
        if address == "auto":
            try:
                ray.init(address="auto", log_to_driver=False)
            except (ConnectionError, RuntimeError):
                ray.init(log_to_driver=False)  # no cluster running: start a local one
        else:
            ray.init(address=address, log_to_driver=False)
    gpus = ray.cluster_resources().get("GPU", 0)
    task = ray.remote(max_retries=0)(run_part_remote)
    opts = {"num_gpus": 1} if gpus > 0 else {"num_cpus": 1}
    refs = {}

    def submit(batch):
        for job in batch:
            job.started_at = job.started_at or now()
            refs[task.options(**opts).remote(job.path, job.sha256, job.out_dir, config,
                                             cache_dir, params_hash, job.started_at,
                                             job.body)] = job

    submit(jobs)
    try:
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                job = refs.pop(ref)
                try:
                    row, combos = ray.get(ref)
                except Exception as e:  # the task's worker died
                    row, combos = error_row(job, params_hash, f"Ray task failed: {e}"), []
                if row is None:  # the file changed
                    submit(sink.again(job))
                else:
                    sink.record(row, combos)
    except BaseException:  # interrupted: no task goes on computing for nobody
        for ref in refs:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise
