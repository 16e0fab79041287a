"""Overnight sweeps: many STL files, resumable, isolated, pipelined.

The driver process alone writes SQLite (``store.py``), one transaction per part. CPU workers
(local processes, or Ray tasks) plan and decompose the next parts while the driver validates
the current one on the GPU (or Warp's CPU device). A failure in one part becomes that part's
error row; the sweep goes on. Rerunning the same command skips parts already done with the same
parameters (content sha256 + params hash).
"""

from __future__ import annotations

import concurrent.futures as cf
import glob
import hashlib
import logging
import multiprocessing
import os
import sys
import time
import traceback
from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.params import Config
from wiregrasp_batch.sweep.store import Store, now

log = logging.getLogger(__name__)


def find_stl_files(inputs) -> list:
    """STL files under folders (recursively) or matching globs; case-insensitive extension.

    Returns sorted absolute paths; raises FileNotFoundError naming an input that matches
    nothing.
    """
    out = set()
    for item in inputs:
        paths = glob.glob(item, recursive=True) if glob.has_magic(item) else [item]
        if not paths:
            raise FileNotFoundError(item)
        for p in paths:
            if os.path.isdir(p):
                for root, _, files in os.walk(p):
                    out.update(os.path.abspath(os.path.join(root, f)) for f in files
                               if f.lower().endswith(".stl"))
            elif os.path.exists(p):
                out.add(os.path.abspath(p))
            else:
                raise FileNotFoundError(p)
    return sorted(out)


def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def part_dir(out: str, sha256: str, path: str) -> str:
    stem = os.path.splitext(os.path.basename(path))[0][:40]
    return os.path.join(out, "parts", f"{stem}-{sha256[:10]}")


@dataclass
class Job:
    path: str
    sha256: str
    out_dir: str
    started_at: str = ""
    crashes: int = 0


def prepare_part(path: str, config: Config, cache_dir, out_dir: str) -> dict:
    """Plan (writing plan.json) and decompose one part (runs in a worker). Never raises:
    returns ``{"error": None, "prepared": Prepared}`` or ``{"error": message}``."""
    try:
        import dataclasses

        from wiregrasp_batch.pipeline import prepare
        from wiregrasp_batch.reporting.results import write_plan

        def on_plan(raw, plan):
            write_plan(out_dir, plan, path, raw.sha256, config.to_dict())

        t0 = time.perf_counter()
        prep = prepare(path, config, cache_dir=cache_dir, on_plan=on_plan)
        if prep.n_grasps == 0:
            return {"error": "no valid quadruple to validate", "plan_s": time.perf_counter() - t0}
        # the plan's bitmaps stay in the worker: the driver needs only what it validates
        return {"error": None, "prepared": dataclasses.replace(prep, plan=None),
                "prepare_s": time.perf_counter() - t0}
    except Exception as e:  # isolation: every failure becomes this part's error row
        from wiregrasp_batch.errors import InputError

        msg = e.message if isinstance(e, InputError) else f"{type(e).__name__}: {e}"
        log.debug("prepare failed for %s\n%s", path, traceback.format_exc())
        return {"error": msg}


def validate_prepared(prep: dict, config: Config, out_dir: str, path: str, sha256: str,
                      params_hash: str, started_at: str):
    """Validate and rank a prepared part; returns (parts row, combination rows). May raise."""
    import json

    from wiregrasp_batch.pipeline import rank, validate
    from wiregrasp_batch.reporting.results import (
        validation_rows,
        validation_summary,
        write_validation,
    )

    t0 = time.perf_counter()
    p = prep["prepared"]
    val = validate(p, config)
    ranking = rank(p, val, config)
    wall = time.perf_counter() - t0 + prep.get("prepare_s", 0.0)
    summary = validation_summary(val, p.n_candidates, wall, config.sim, p.n_valid, ranking)
    write_validation(out_dir, val, summary, config.to_dict(), p.indices, path, sha256, ranking,
                     config.trials.ranking_size)
    row = {"sha256": sha256, "params_hash": params_hash, "path": path, "status": "done",
           "error": None, "n_candidates": summary["n_candidates"],
           "n_combinations": summary["n_combinations"], "n_success": summary["n_success"],
           "n_fall": summary["n_fall"], "n_tilt": summary["n_tilt"],
           "n_unstable": summary["n_unstable"], "success_rate": summary["success_rate"],
           "backend": summary["backend"], "device": summary["device"], "wall_s": wall,
           "started_at": started_at, "finished_at": now(), "out_dir": out_dir,
           "summary_json": json.dumps(summary)}
    return row, validation_rows(val, p.indices, ranking)


def error_row(job: Job, params_hash: str, message: str) -> dict:
    return {"sha256": job.sha256, "params_hash": params_hash, "path": job.path,
            "status": "error", "error": message, "started_at": job.started_at or now(),
            "finished_at": now(), "out_dir": job.out_dir}


def run_part_remote(path, sha256, out_dir, config: Config, cache_dir, params_hash, started_at):
    """Prepare + validate one part in one task (the Ray path). Never raises."""
    job = Job(path, sha256, out_dir, started_at)
    prep = prepare_part(path, config, cache_dir, out_dir)
    if prep["error"]:
        return error_row(job, params_hash, prep["error"]), []
    try:
        return validate_prepared(prep, config, out_dir, path, sha256, params_hash, started_at)
    except Exception as e:
        return error_row(job, params_hash, f"{type(e).__name__}: {e}"), []


class Progress:
    """One status line on a terminal (or a log line per part with ``quiet``)."""

    def __init__(self, total: int, quiet: bool, stream=None):
        self.total, self.quiet = total, quiet
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() and not quiet
        self.done = self.failed = self.combos = 0
        self.t0 = time.perf_counter()

    def part(self, row: dict) -> None:
        if row["status"] == "done":
            self.done += 1
            self.combos += row.get("n_combinations") or 0
        else:
            self.failed += 1
        name = os.path.basename(row["path"])
        if self.quiet or not self.tty:
            what = (f"{row['n_combinations']} combinations, {row['n_success']} success"
                    if row["status"] == "done" else f"error: {row['error']}")
            self.stream.write(f"[{self.done + self.failed}/{self.total}] {name}: {what}\n")
        self.line()

    def line(self) -> None:
        if not self.tty:
            return
        el = time.perf_counter() - self.t0
        n = self.done + self.failed
        left = self.total - n
        rate = self.combos / el if el > 0 else 0.0
        eta = el / n * left if n else float("nan")
        eta_s = "?" if not np.isfinite(eta) else time.strftime("%H:%M:%S", time.gmtime(eta))
        self.stream.write(f"\rparts done {self.done}, failed {self.failed}, remaining {left} | "
                          f"{rate:.1f} combinations/s | ETA {eta_s}   ")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def run_sweep(inputs, out: str, config: Config, cache_dir=None, workers: int | None = None,
              retry_errors: bool = False, quiet: bool = False, ray_address: str | None = None,
              stream=None) -> dict:
    """Run a sweep; returns {'done': n, 'failed': n, 'skipped': n, 'rows': [...]}."""
    os.makedirs(out, exist_ok=True)
    files = find_stl_files(inputs)
    store = Store(os.path.join(out, "results.sqlite"))
    params_hash = config.params_hash()
    jobs, seen, skipped, skipped_errors = [], {}, 0, 0
    for path in files:
        try:
            sha = file_sha256(path)
        except OSError as e:
            sha = hashlib.sha256(path.encode()).hexdigest()
            store.write_part(error_row(Job(path, sha, ""), params_hash,
                                       f"cannot read file ({e.strerror})"))
            continue
        store.add_path(sha, path)
        if sha in seen:  # same content: computed once
            continue
        seen[sha] = path
        status = store.status(sha, params_hash)
        if status == "done" or (status == "error" and not retry_errors):
            skipped += 1
            skipped_errors += status == "error"
            continue
        jobs.append(Job(path, sha, part_dir(out, sha, path)))
    progress = Progress(len(jobs), quiet, stream)
    rows = []

    def record(row, combos=()):
        store.write_part(row, combos)
        rows.append(row)
        progress.part(row)

    try:
        if ray_address is not None:
            _run_ray(jobs, config, cache_dir, params_hash, ray_address, record)
        else:
            _run_local(jobs, config, cache_dir, params_hash, workers, record)
    finally:
        progress.close()
        store.close()
    return {"done": sum(r["status"] == "done" for r in rows),
            "failed": sum(r["status"] == "error" for r in rows), "skipped": skipped,
            "skipped_errors": skipped_errors,
            "rows": rows, "files": len(files)}


def _run_local(jobs, config, cache_dir, params_hash, workers, record):
    """Workers prepare ahead (bounded look-ahead); the driver validates in completion order."""
    workers = workers or max(1, (os.cpu_count() or 2) - 1)
    ctx = multiprocessing.get_context("spawn")  # never fork a process that holds CUDA
    pending = list(jobs)
    inflight = {}
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    try:
        while pending or inflight:
            while pending and len(inflight) < workers + 1:
                job = pending.pop(0)
                job.started_at = job.started_at or now()
                inflight[pool.submit(prepare_part, job.path, config, cache_dir,
                                     job.out_dir)] = job
            done, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
            broken = False
            for fut in done:
                job = inflight.pop(fut)
                try:
                    prep = fut.result()
                except cf.process.BrokenProcessPool:
                    broken = True
                    job.crashes += 1
                    if job.crashes >= 2:
                        record(error_row(job, params_hash, "worker process died while "
                                                            "preparing this part"))
                    else:
                        pending.insert(0, job)
                    continue
                _validate_and_record(job, prep, config, params_hash, record)
            if broken:
                for job in list(inflight.values()):
                    job.crashes += 1
                    pending.insert(0, job)
                inflight.clear()
                pool.shutdown(wait=False, cancel_futures=True)
                pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _validate_and_record(job, prep, config, params_hash, record):
    if prep["error"]:
        record(error_row(job, params_hash, prep["error"]))
        return
    try:
        row, combos = validate_prepared(prep, config, job.out_dir, job.path, job.sha256,
                                        params_hash, job.started_at)
    except Exception as e:  # isolation: a simulation failure is this part's error
        log.debug("validation failed for %s\n%s", job.path, traceback.format_exc())
        record(error_row(job, params_hash, f"{type(e).__name__}: {e}"))
        return
    record(row, combos)


def _run_ray(jobs, config, cache_dir, params_hash, address, record):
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
    for job in jobs:
        job.started_at = now()
        refs[task.options(**opts).remote(job.path, job.sha256, job.out_dir, config, cache_dir,
                                         params_hash, job.started_at)] = job
    while refs:
        ready, _ = ray.wait(list(refs), num_returns=1)
        for ref in ready:
            job = refs.pop(ref)
            try:
                row, combos = ray.get(ref)
            except Exception as e:  # the task's worker died
                row, combos = error_row(job, params_hash, f"Ray task failed: {e}"), []
            record(row, combos)
