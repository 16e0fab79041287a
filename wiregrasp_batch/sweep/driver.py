"""Overnight sweeps: many STL files, resumable, isolated, pipelined.

The driver process alone writes SQLite (``store.py``), one transaction per part. CPU workers
(local processes: ``pool.run_local``) plan and decompose the next parts while the driver
validates one after the other on the GPU (or the CPU's cores), taking the parts in the order
they became ready; on Ray (``pool.run_ray``) CPU tasks prepare and GPU tasks validate. Each
part's results are written and stored as it finishes, and the sweep's rate (``rate.py``) goes to
``OUT/sweep.json`` with them. A failure in one part becomes that
part's error row; the sweep goes on. Rerunning the same command skips parts already done with
the same parameters (content sha256 + params hash). A file of several bodies gives one part per
body (``jobs.py``); a part without a valid quadruple is done, with no combination and the
reason in its row. Progress goes to an optional ``progress`` callback ('part' events), never to
the terminal. A file that cannot be read is an error row too, counted as failed.

Every folder a sweep makes in OUT refuses a planted link (``files.make_dir``), the lock file is
never opened through one (``files.open_lock``), and a store that cannot be written (a full disk)
stops the sweep with an ``OutputError``, every part stored before kept. A file changed while the
sweep runs is found again from its new content (``tasks.py``).

A sweep holds an exclusive lock on its OUT folder, and opens its store (which checks the file)
before it reads any input.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import logging
import os
import time

from wiregrasp_batch.errors import InputError, OutputError
from wiregrasp_batch.files import as_text, open_lock
from wiregrasp_batch.params import Config
from wiregrasp_batch.progress import emit
from wiregrasp_batch.sweep import pool, tasks
from wiregrasp_batch.sweep.inputs import find_stl_files
from wiregrasp_batch.sweep.jobs import MAX_CHANGES, Job, Work, path_key
from wiregrasp_batch.sweep.rate import SweepRate
from wiregrasp_batch.sweep.rows import PartRow, SweepResult
from wiregrasp_batch.sweep.store import Store

log = logging.getLogger(__name__)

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
              progress=None, wait: bool = False, ahead: int | None = None) -> SweepResult:
    """Run a sweep of the STL files under ``inputs`` (folders or globs) into ``out``.

    ``progress``: told after each part ('part' events of ``wiregrasp_batch.progress``); each
    part's outcome is also logged at INFO level. Lists the inputs first (reading none of them:
    no STL file found, nothing is made, not even OUT), then holds ``out``'s lock throughout
    (:func:`sweep_lock`; ``wait``: wait for it) and checks the store before reading any input.
    The result's ``failed`` counts every part that did not finish in this run, files that
    could not be read included; its ``rate`` is ``OUT/sweep.json``'s document (``rate.py``),
    written after every part and at the end. ``workers``: local processes preparing parts
    (default: the cores less one); ``ahead``: prepared parts that may wait for the validation
    (default: ``workers``; 0: none is prepared while one is validated; ``pool.run_local``).

    Raises
    ------
    FileNotFoundError
        An input that matches nothing (a glob) or does not exist.
    OutputError
        The store could not be written (a full disk): the sweep stops, what it stored before
        is kept.
    """
    files = find_stl_files(inputs)
    if not files:
        return SweepResult(files=0)
    os.makedirs(out, exist_ok=True)
    with sweep_lock(out, wait):
        store = Store(os.path.join(out, "results.sqlite"))
        try:
            work = Work(store, config, os.path.abspath(out), retry_errors)
            rate = SweepRate(out, work.params_hash)
            for path, problem in files:
                work.add_file(path, problem)
            rate.skipped = work.skipped
            sink = _Sink(work, cache_dir, progress, rate)
            sink.run(ray_address, workers, ahead)
            return SweepResult(files=len(files), rows=tuple(sink.rows), skipped=work.skipped,
                               skipped_errors=work.skipped_errors,
                               rate=rate.write(finished=True))
        finally:
            store.close()


class _Sink:
    """Where the sweep's outcomes go: each part's row into the store, the rows of this run,
    its rate, the progress; and the parts of a file that changed, found again."""

    def __init__(self, work: Work, cache_dir, progress, rate: SweepRate):
        self.work, self.cache_dir, self.progress, self.rate = work, cache_dir, progress, rate
        self.rows = []
        self.total = len(work.jobs) + len(work.failed)  # grows when a file changed

    def run(self, ray_address, workers, ahead=None) -> None:
        """Record the rows of the files that failed already, then compute every job."""
        emit(self.progress, "part", 0, self.total)
        for row in self.work.failed:
            self.record(row)
        w = self.work
        if ray_address is not None:
            self.rate.where = "ray"
            self.rate.workers, self.rate.validators = pool.run_ray(
                w.jobs, lambda job: (tasks.prepare_remote, self._prepare_args(job)),
                lambda job, ready: (tasks.finish_part, (job, ready, w.config, w.params_hash,
                                                        self.cache_dir)),
                self.prepared, self.finished, self.record_error, ray_address)
        else:
            self.rate.workers = workers or pool.default_workers()
            self.rate.ahead = pool.default_ahead(self.rate.workers) if ahead is None else ahead
            pool.run_local(w.jobs, lambda job: (tasks.prepare_part, self._prepare_args(job)),
                           self.prepared, self.lost, self.rate.workers, self.rate.ahead,
                           nice=pool.WORKER_NICE,
                           on_start=lambda: tasks.start_validation(w.config) if w.jobs else None)

    def _prepare_args(self, job: Job) -> tuple:
        w = self.work
        return job.path, w.config, self.cache_dir, job.out_dir, job.part, job.sha256

    def record(self, row: PartRow, combos=(), cost=None, since: float | None = None) -> None:
        """Store ``row`` (and its combinations), add it to the rate (``cost``: what it cost,
        ``rate.PartCost``; ``since``: when the driver took the part, its validating worker's
        seconds then counted from there to the row stored) and tell the progress."""
        # stored relative to OUT, so that OUT can move and ``report OUT`` works from anywhere
        row = row.replace(out_dir=os.path.relpath(row.out_dir, self.work.out)
                          if row.out_dir else None)
        job = self.work.seen.get(row.sha256)
        if job is not None and job.also and row.summary_json:
            # the bodies whose results are this row's: copies in its file, equal bodies elsewhere
            row = row.replace(summary_json=json.dumps({**json.loads(row.summary_json),
                                                       "copies": job.copies,
                                                       "copy_bodies": job.also}))
        key = path_key(row.path)
        stale = [] if row.sha256 == key else [(key, row.params_hash)]
        self.work.store.write_part(row.to_dict(), combos, replaces=stale)
        self.rows.append(row.replace(copies=job.copies if job is not None else 1))
        if cost is not None and since is not None:
            cost = dataclasses.replace(cost, busy_s=time.perf_counter() - since)
        self.rate.add(row.status, cost)
        self.rate.write()
        log.info("[%d/%d] %s: %s", len(self.rows), self.total, row.name, row.outcome())
        emit(self.progress, "part", len(self.rows), self.total,
             label=as_text(os.path.basename(row.path)))

    def prepared(self, job: Job, ready) -> list:
        """A worker's answer (``tasks.Ready``): the part finished here and recorded, the
        driver's seconds on it its validating worker's. Returns the jobs of its file found
        again, where it changed."""
        t0 = time.perf_counter()
        done = tasks.finish_part(job, ready, self.work.config, self.work.params_hash,
                                 self.cache_dir)
        return self.finished(job, done, t0)

    def finished(self, job: Job, done: tasks.Finished, since: float | None = None) -> list:
        """A finished part (``tasks.Finished``): recorded (``since``: when the driver, its
        validating worker, took it); a row None (its file changed): returns the jobs of the
        file found again."""
        if done.row is None:
            return self.again(job)
        self.record(done.row, done.combinations, done.cost, since)
        return []

    def lost(self, job: Job) -> None:
        self.record_error(job, "worker process died while preparing this part")

    def record_error(self, job: Job, message: str) -> None:
        self.record(PartRow.failed(job, self.work.params_hash, message))

    def again(self, job: Job) -> list:
        """The jobs of the file a worker found changed, found again from what it holds now;
        once it changed ``MAX_CHANGES`` times, its error row instead."""
        w = self.work
        w.store.forget_path(job.sha256, job.path)
        self.total -= 1
        if job.changes + 1 >= MAX_CHANGES:
            self.total += 1
            self.record_error(Job(job.path, path_key(job.path), "", job.started_at),
                        f"the file changed {MAX_CHANGES} times while the sweep ran (still "
                        f"being written?); rerun the sweep once it is complete")
            return []
        n_jobs, n_bad = len(w.jobs), len(w.failed)
        log.info("%s changed while the sweep ran: its parts are found again",
                 as_text(job.path))
        # this job's part is not computed: its content, if the file still holds it, is a new
        # job (the file's other parts, each found changed by its own worker, likewise)
        w.seen.pop(job.sha256, None)
        w.add_file(job.path, changes=job.changes + 1)
        new, bad = w.jobs[n_jobs:], w.failed[n_bad:]
        self.total += len(new) + len(bad)
        for row in bad:
            self.record(row)
        return new
