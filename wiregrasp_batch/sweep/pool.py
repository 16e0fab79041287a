"""Where a sweep's parts are prepared: a pool of local worker processes ahead of the driver,
or one Ray task per part.

Workers ignore Ctrl-C and die with the driver however it dies (``children.die_with_parent``);
a driver stopped by Ctrl-C, SIGTERM or an error kills them on its way out, so no process goes
on computing for nobody. A worker that dies (CoACD aborting, the OOM killer) loses what was in
flight: those parts run again, and a part lost twice is given up.

Both runners take ``task(job) -> (function, args)``, what a worker (or Ray task) runs for a
job, and ``on_result(job, result)``, the driver's use of its answer, which returns jobs to run
too (a changed file's parts, found again).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import importlib.util
import logging
import multiprocessing
import os
import signal
import socket
import sys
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


def _worker_init(parent_pid: int) -> None:
    """Runs first in every worker: ignore Ctrl-C (the driver takes the workers down), take
    SIGTERM again (blocked while the driver started it), die with the driver, however it
    dies, and say a library's warning (NumPy's RuntimeWarnings) in one line, not Python's
    two."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
    die_with_parent(parent_pid)
    warnings.showwarning = _one_line_warning


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    sys.stderr.write(f"warning: {category.__name__}: {one_line(message)}\n")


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


def run_local(jobs: list, task, on_result, on_lost, workers: int | None = None) -> None:
    """Run ``jobs`` on ``workers`` processes (default: cores - 1) ahead of the driver (a
    bounded look-ahead), the driver taking their answers in completion order.

    ``on_lost(job)``: a part whose worker died twice. Whatever ends the driver early (Ctrl-C,
    SIGTERM, an error) kills the workers first.
    """
    workers = workers or max(1, (os.cpu_count() or 2) - 1)
    pending = list(jobs)
    inflight = {}
    pool = _new_pool(workers)
    try:
        while pending or inflight:
            refused = _submit(pool, pending, inflight, workers + 1, task)
            done = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)[0] if inflight else ()
            if _finish(done, inflight, pending, on_result, on_lost) or refused:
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


def _submit(pool, pending, inflight, limit: int, task) -> bool:
    """Submit pending jobs until ``limit`` are in flight; returns True if the pool refused one
    (a worker died since the last look: the pool is broken)."""
    while pending and len(inflight) < limit:
        job = pending[0]
        job.started_at = job.started_at or now()
        fn, args = task(job)
        try:
            with _signals_blocked():  # submit may start a worker process
                fut = pool.submit(fn, *args)
        except cf.process.BrokenProcessPool:
            return True
        inflight[fut] = pending.pop(0)
    return False


def _finish(done, inflight, pending, on_result, on_lost) -> bool:
    """Hand the answers ``done`` to ``on_result``; returns whether a worker died (its part is
    run again once, then given to ``on_lost``)."""
    broken = False
    for fut in done:
        job = inflight.pop(fut)
        try:
            result = fut.result()
        except cf.process.BrokenProcessPool:
            broken = True
            job.crashes += 1
            if job.crashes >= 2:
                on_lost(job)
            else:
                pending.insert(0, job)
            continue
        pending[:0] = on_result(job, result)
    return broken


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


def run_ray(jobs: list, task, on_result, on_failed, address: str) -> None:
    """One Ray task per job (one GPU each where the cluster has GPUs), on the cluster at
    ``address``. ``on_failed(job, message)``: a task whose worker died. Interrupted, it
    cancels every task still running."""
    ray = lazy.ray
    _connect_ray(address)
    opts = {"num_gpus": 1} if ray.cluster_resources().get("GPU", 0) > 0 else {"num_cpus": 1}
    remote, refs = {}, {}

    def submit(batch):
        for job in batch:
            job.started_at = job.started_at or now()
            fn, args = task(job)
            if fn not in remote:
                remote[fn] = ray.remote(max_retries=0)(fn)
            refs[remote[fn].options(**opts).remote(*args)] = job

    submit(jobs)
    try:
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                job = refs.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as e:  # the task's worker died
                    on_failed(job, f"Ray task failed: {e}")
                    continue
                submit(on_result(job, result))
    except BaseException:  # interrupted: no task goes on computing for nobody
        for ref in refs:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise
