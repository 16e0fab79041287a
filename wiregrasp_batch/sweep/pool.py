"""Where a sweep's parts are prepared and validated: local worker processes planning and
decomposing ahead of the driver, which validates; or Ray tasks, a CPU task preparing each part
and a GPU task (a CPU one on a cluster without GPUs) validating it.

Locally a thread of the driver (:class:`Ahead`) keeps every worker on the next parts while the
driver's main thread validates, and hands the prepared parts over in the order they became
ready. The workers run at a lower priority (``WORKER_NICE``), so that the validation, which
every part waits for, gets the cores the moment it needs them.

Workers ignore Ctrl-C and die with the driver however it dies (``children.die_with_parent``);
a driver stopped by Ctrl-C, SIGTERM or an error kills them on its way out, so no process goes
on computing for nobody. A worker that dies (CoACD aborting, the OOM killer) loses what was in
flight: those parts run again, and a part lost twice is given up.

The runners take ``task(job) -> (function, args)``, what a worker (or Ray task) runs for a
job, and ``on_result(job, result)``, the driver's use of its answer, which returns jobs to run
too (a changed file's parts, found again).
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import importlib.util
import logging
import multiprocessing
import os
import signal
import socket
import sys
import threading
import warnings

from wiregrasp_batch import lazy
from wiregrasp_batch.children import die_with_parent
from wiregrasp_batch.errors import ParamError, one_line
from wiregrasp_batch.sweep.store import now

QUIET_TRACKER = "ignore:resource_tracker:UserWarning"
"""A warning filter for multiprocessing's resource tracker: when the driver is killed
(SIGKILL) the tracker removes the pool's semaphores and warns that they "leaked", which says
nothing the user can act on. It is passed to the tracker on its command line (``-W``), which
multiprocessing builds from ``sys.warnoptions`` when it starts it."""

WORKER_NICE = 10
"""How much lower than the driver's a worker's scheduling priority is (``os.nice``; its CoACD
process inherits it): the decompositions take the cores the validation leaves idle. On a GPU
machine the thread that feeds the GPU (and the MuJoCo C tail on all cores) runs the moment it
has work; on a CPU-only machine MuJoCo C's threads, one per core, are not held up by a
decomposition beside them (at one priority the validation ran at half its speed while a part
was decomposed: docs/performance.md, "A sweep's schedule")."""


def _worker_init(parent_pid: int, nice: int = 0) -> None:
    """Runs first in every worker: ignore Ctrl-C (the driver takes the workers down), take
    SIGTERM again (blocked while the driver started it), die with the driver, however it
    dies, lower its priority by ``nice``, and say a library's warning (NumPy's
    RuntimeWarnings) in one line, not Python's two."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
    die_with_parent(parent_pid)
    if nice:
        with contextlib.suppress(OSError):
            os.nice(nice)
    warnings.showwarning = _one_line_warning


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    sys.stderr.write(f"warning: {category.__name__}: {one_line(message)}\n")


def _new_pool(workers: int, nice: int = 0):
    if QUIET_TRACKER not in sys.warnoptions:
        sys.warnoptions.append(QUIET_TRACKER)
    ctx = multiprocessing.get_context("spawn")  # never fork a process that holds CUDA
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                  initargs=(os.getpid(), nice))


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


def default_workers() -> int:
    """Worker processes of a local sweep: the cores less one, left to the driver, which
    validates."""
    return max(1, (os.cpu_count() or 2) - 1)


def default_ahead(workers: int) -> int:
    """Prepared parts that may wait for the validation by default: one per worker."""
    return workers


def run_local(jobs: list, task, on_result, on_lost, workers: int | None = None,
              ahead: int | None = None, on_start=None, nice: int = 0) -> None:
    """Run ``jobs`` on ``workers`` processes (default :func:`default_workers`) ahead of the
    driver, the driver taking their answers in the order they became ready (:class:`Ahead`:
    the workers go on with the next jobs while the driver uses an answer; at most ``ahead``
    answers, default ``workers``, wait for it; 0: no job starts while the driver uses one).

    ``on_lost(job)``: a part whose worker died twice. ``on_start()``: run by the driver once
    the workers have their first jobs, before it waits for an answer. ``nice``: the workers'
    priority below the driver's (``WORKER_NICE`` for a sweep). Whatever ends
    the driver early (Ctrl-C, SIGTERM, an error) kills the workers first.
    """
    workers = workers or default_workers()
    feeder = Ahead(jobs, task, workers, default_ahead(workers) if ahead is None else ahead,
                   nice).start()
    try:
        if on_start is not None:
            on_start()
        while (item := feeder.next()) is not None:
            job, answer = item
            if answer is LOST:
                on_lost(job)
            else:
                feeder.add(on_result(job, answer))
    except BaseException:
        feeder.close(kill=True)
        raise
    feeder.close()


def _block_signals_here() -> None:
    """Block SIGINT and SIGTERM in the calling thread for good (a thread of the driver's own):
    the main thread alone takes them, and the processes this thread starts inherit the mask
    (a worker unblocks SIGTERM itself)."""
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


LOST = object()
"""The answer :class:`Ahead` queues for a job whose worker died twice."""


class Ahead:
    """The workers' side of :func:`run_local`: a thread of the driver that keeps every worker
    busy with the next jobs while the driver's main thread uses the answers.

    The thread starts a job as soon as a worker is free, as long as fewer than ``workers +
    ahead`` jobs are in flight or answered and not yet taken, and queues each answer as it
    comes: :meth:`next` hands them over in the order they became ready. So the driver never
    waits on a job that could have been started earlier, and at most ``ahead`` answers wait
    for it (each holds a prepared part in memory). With ``ahead`` 0 no job starts while the
    main thread holds an answer (between two calls of :meth:`next`): with one worker, each
    part is prepared, then used, one after the other. A worker that dies breaks the pool: the
    jobs in flight run again in a new one, and a job lost twice is answered :data:`LOST`.

    The main thread's calls (:meth:`next`, :meth:`add`, :meth:`close`) and the thread share
    the queues under one lock; the pool itself is touched by the thread alone, outside the
    lock.

    Parameters
    ----------
    jobs : list
        The jobs, started in this order.
    task : callable(job) -> (function, args)
        What a worker runs for a job.
    workers : int
        Worker processes.
    ahead : int
        Answers that may wait for the main thread (0: none, and no job starts while it holds
        one).
    nice : int
        How much lower the workers' priority is than the driver's (``os.nice``).
    """

    def __init__(self, jobs, task, workers: int, ahead: int, nice: int = 0):
        self.task, self.workers, self.ahead, self.nice = task, workers, max(0, ahead), nice
        self.held = False  # the main thread holds an answer (between two next() calls)
        self.cond = threading.Condition()
        self.pending = collections.deque(jobs)
        self.ready = collections.deque()  # (job, answer or LOST), in the order they came
        self.inflight = {}  # future -> job
        self.starting = 0  # jobs taken from pending, not yet submitted
        self.stopping = False
        self.kill = False
        self.error = None  # what ended the thread, raised by next()
        self.wake = cf.Future()  # set to wake the thread from its wait on the workers
        self.thread = threading.Thread(target=self._run, name="wiregrasp-ahead", daemon=True)

    def start(self) -> Ahead:
        self.thread.start()
        return self

    # ---- the main thread's side ----

    def next(self, poll_s: float = 1.0):
        """The next (job, answer) in the order they became ready, waiting for one; None once
        every job is answered and taken. The wait wakes every ``poll_s`` so that a signal
        delivered to another thread is handled."""
        with self.cond:
            self.held = False
            self._wake()  # the last answer used: room for one more ahead
            while True:
                if self.error is not None:
                    raise self.error
                if self.ready:
                    item = self.ready.popleft()
                    self.held = True
                    self._wake()  # room for one more ahead (ahead > 0)
                    return item
                if not (self.pending or self.inflight or self.starting):
                    return None
                self.cond.wait(poll_s)

    def add(self, jobs) -> None:
        """Jobs to start before the others still pending (a changed file's parts)."""
        if jobs:
            with self.cond:
                self.pending.extendleft(reversed(list(jobs)))
                self._wake()

    def close(self, kill: bool = False, timeout_s: float = 60.0) -> None:
        """Stop the thread and the pool: ``kill`` kills the workers now (an interrupted or
        failed sweep), else the pool (idle by then) is shut down."""
        with self.cond:
            self.stopping, self.kill = True, kill
            self._wake()
        if self.thread.is_alive():
            self.thread.join(timeout_s)

    # ---- the thread ----

    def _wake(self) -> None:  # under the lock
        if not self.wake.done():
            self.wake.set_result(None)

    def _take(self) -> list:
        """Jobs to submit now (under the lock): while a worker is free and there is room."""
        picked = []
        if self.held and not self.ahead:
            return picked
        while (self.pending and len(self.inflight) + self.starting < self.workers
               and len(self.inflight) + self.starting + len(self.ready)
               < self.workers + self.ahead):
            picked.append(self.pending.popleft())
            self.starting += 1
        return picked

    def _run(self) -> None:
        _block_signals_here()
        pool = None
        try:
            pool = _new_pool(self.workers, self.nice)
            while True:
                with self.cond:
                    if self.stopping:
                        break
                    self.wake = cf.Future()
                    picked = self._take()
                broken = self._submit(pool, picked)
                if not broken:
                    with self.cond:
                        waits = [*self.inflight, self.wake]
                    cf.wait(waits, return_when=cf.FIRST_COMPLETED)
                broken = self._collect() or broken
                if broken:  # every job in flight runs again (once: LOST the second time)
                    with self.cond:
                        for job in self.inflight.values():
                            self._lost(job)
                        self.inflight.clear()
                        self.cond.notify_all()
                    _kill_pool(pool)
                    pool = _new_pool(self.workers, self.nice)
        except BaseException as e:  # told to the main thread, which raises it
            with self.cond:
                self.error, self.kill = e, True
                self.cond.notify_all()
        finally:
            if pool is not None:
                if self.kill:
                    _kill_pool(pool)
                else:
                    pool.shutdown(wait=True)

    def _submit(self, pool, picked: list) -> bool:
        """Submit the jobs ``picked``; True if the pool refused one (a worker died since the
        last look): that one and the rest go back to the front of the queue."""
        for k, job in enumerate(picked):
            job.started_at = job.started_at or now()
            fn, args = self.task(job)
            try:
                fut = pool.submit(fn, *args)
            except cf.process.BrokenProcessPool:
                with self.cond:
                    self.pending.extendleft(reversed(picked[k:]))
                    self.starting -= len(picked) - k
                return True
            with self.cond:
                self.inflight[fut] = job
                self.starting -= 1
        return False

    def _collect(self) -> bool:
        """Queue the answers that came; returns whether a worker died (the pool is broken)."""
        with self.cond:
            broken = False
            for fut in [f for f in self.inflight if f.done()]:
                job = self.inflight.pop(fut)
                try:
                    self.ready.append((job, fut.result()))
                except cf.process.BrokenProcessPool:
                    broken = True
                    self._lost(job)
            self.cond.notify_all()
            return broken

    def _lost(self, job) -> None:  # under the lock
        job.crashes += 1
        if job.crashes >= 2:
            self.ready.append((job, LOST))
        else:
            self.pending.appendleft(job)


def check_ray_address(address: str, timeout_s: float = 5.0) -> None:
    """Refuse a ``--ray`` address before any work: Ray not installed, an address of another
    form than 'auto', HOST:PORT or ray://HOST:PORT, or one where nothing takes a connection
    within ``timeout_s`` (Ray itself would wait minutes, printing its own lines).

    Raises
    ------
    ParamError
        What is wrong, naming the option and the address.
    """
    flag = f"--ray {address}"
    if importlib.util.find_spec("ray") is None:
        raise ParamError(f"{flag}: Ray is not installed (pip install 'wiregrasp_batch[ray]')")
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    host = host.removeprefix("[").removesuffix("]")  # an IPv6 address
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ParamError(f"{flag}: not an address (auto, HOST:PORT or ray://HOST:PORT)")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        why = e.strerror or str(e) or type(e).__name__
        raise ParamError(f"{flag}: nothing answers there ({why})") from None


def _connect_ray(address: str) -> None:
    """Join the Ray cluster at ``address`` ('auto': the running one, else a local one)."""
    ray = lazy.ray
    if ray.is_initialized():
        return
    quiet = {"log_to_driver": False, "logging_level": logging.ERROR}  # its lines not ours
    if address != "auto":
        ray.init(address=address, **quiet)
        return
    try:
        ray.init(address="auto", **quiet)
    except (ConnectionError, RuntimeError):
        ray.init(**quiet)  # no cluster running: start a local one


def ray_slots(resources: dict) -> tuple:
    """(prepare tasks, validation tasks) a Ray cluster of ``resources`` (its
    ``cluster_resources()``) runs at once: a validation task per GPU, the CPUs less one per GPU
    (each validation keeps a core) for the preparing; without a GPU, validations and
    preparations share the CPUs."""
    cpus, gpus = int(resources.get("CPU", 1)), int(resources.get("GPU", 0))
    if gpus:
        return max(1, cpus - gpus), gpus
    return max(1, cpus), max(1, cpus)


def run_ray(jobs: list, prepare, finish, on_prepared, on_finished, on_failed,
            address: str) -> tuple:
    """Each job as two Ray tasks on the cluster at ``address``: ``prepare(job) -> (function,
    args)`` on one CPU, whose function returns (head, ready): head None for a part prepared
    (``ready``, left in Ray's object store), else a small answer the driver takes itself
    (``on_prepared(job, head)``: an error, a changed file); then ``finish(job, ready_ref) ->
    (function, args)`` validating it on one GPU (one CPU on a cluster without GPUs), given
    the object, never through the driver: ``on_finished(job, result)``. Both callbacks
    return jobs to run too. Preparations start as soon as a CPU is free for them
    (:func:`ray_slots`) while at most as many prepared parts as they wait for a validation.
    ``on_failed(job, message)``: a task whose worker died. Interrupted, it cancels every task
    still running. Returns :func:`ray_slots`: (preparations, validations) run at once."""
    ray = lazy.ray
    _connect_ray(address)
    resources = ray.cluster_resources()
    run = _RayRun(ray, jobs, prepare, finish, on_prepared, on_finished, on_failed,
                  *ray_slots(resources), resources.get("GPU", 0) > 0)
    run.top_up()
    try:
        while run.preparing or run.validating:
            (ref,), _ = ray.wait([*run.preparing, *run.validating], num_returns=1)
            if ref in run.preparing:
                run.prepared(ref)
            else:
                run.validated(ref)
            run.top_up()
    except BaseException:  # interrupted: no task goes on computing for nobody
        for ref in [*run.preparing, *run.validating]:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise
    return run.n_prep, run.n_val


class _RayRun:
    """The tasks of :func:`run_ray` in flight: head ref -> (job, ready ref) while preparing,
    result ref -> job while validating, and the jobs still to start."""

    def __init__(self, ray, jobs, prepare, finish, on_prepared, on_finished, on_failed,
                 n_prep: int, n_val: int, gpu: bool):
        self.ray, self.prepare, self.finish = ray, prepare, finish
        self.on_prepared, self.on_finished, self.on_failed = on_prepared, on_finished, on_failed
        self.n_prep, self.n_val = n_prep, n_val
        self.on_gpu = {"num_gpus": 1} if gpu else {"num_cpus": 1}
        self.remote, self.preparing, self.validating = {}, {}, {}
        self.pending = collections.deque(jobs)

    def start(self, fn, args, opts):
        if fn not in self.remote:
            self.remote[fn] = self.ray.remote(max_retries=0)(fn)
        return self.remote[fn].options(**opts).remote(*args)

    def top_up(self) -> None:
        """Start preparations while a CPU is free for one and at most as many prepared parts
        as they wait for a validation."""
        while (self.pending and len(self.preparing) < self.n_prep
               and len(self.preparing) + len(self.validating) < 2 * self.n_prep + self.n_val):
            job = self.pending.popleft()
            job.started_at = job.started_at or now()
            fn, args = self.prepare(job)
            head, ready = self.start(fn, args, {"num_cpus": 1, "num_returns": 2})
            self.preparing[head] = (job, ready)

    def _more(self, new) -> None:
        self.pending.extendleft(reversed(list(new)))

    def prepared(self, ref) -> None:
        """A preparation done: its part goes on to a validation, or its answer to the driver."""
        job, ready = self.preparing.pop(ref)
        try:
            head = self.ray.get(ref)
        except Exception as e:  # the task's worker died
            self.on_failed(job, f"Ray task failed: {e}")
            return
        if head is None:
            fn, args = self.finish(job, ready)
            self.validating[self.start(fn, args, self.on_gpu)] = job
        else:
            self._more(self.on_prepared(job, head))

    def validated(self, ref) -> None:
        """A validation done: its result to the driver."""
        job = self.validating.pop(ref)
        try:
            result = self.ray.get(ref)
        except Exception as e:
            self.on_failed(job, f"Ray task failed: {e}")
            return
        self._more(self.on_finished(job, result))
