"""Overnight sweeps: many STL files, resumable, isolated, pipelined.

The driver process alone writes SQLite (``store.py``), one transaction per part. CPU workers
(local processes, or Ray tasks) plan and decompose the next parts while the driver validates
the current one on the GPU (or Warp's CPU device). A failure in one part becomes that part's
error row; the sweep goes on. Rerunning the same command skips parts already done with the same
parameters (content sha256 + params hash). A file of several bodies gives one part per body,
keyed by the body's own mesh hash, so identical copies (in one file or many) are computed once;
a part without a valid quadruple is done, with no combination and the reason in its row.
Progress goes to an optional ``progress`` callback ('part' events), never to the terminal.
"""

from __future__ import annotations

import concurrent.futures as cf
import glob
import hashlib
import logging
import multiprocessing
import os
import time
import traceback
from dataclasses import dataclass

from wiregrasp_batch.params import Config
from wiregrasp_batch.progress import emit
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


def part_dir(out: str, sha256: str, path: str, body: int | None = None) -> str:
    stem = os.path.splitext(os.path.basename(path))[0][:40]
    if body is not None:
        stem += f"_body_{body}"
    return os.path.join(out, "parts", f"{stem}-{sha256[:10]}")


@dataclass
class Job:
    path: str
    sha256: str
    out_dir: str
    started_at: str = ""
    crashes: int = 0
    body: int | None = None  # the body of the file (None: the whole file)
    copies: int = 1  # bodies with this mesh hash found in the sweep's files


def _body_of(path: str, config: Config, body: int | None, sha256: str):
    """The part a job plans: the whole file, or body ``body`` of it (checked against its
    hash, in case the file changed since the driver split it)."""
    from wiregrasp_batch.pipeline import split_bodies

    bodies = split_bodies(path, config)
    if body is None:
        return bodies[0] if len(bodies) == 1 else None
    if body >= len(bodies) or bodies[body].sha256 != sha256:
        raise ValueError("the file changed while the sweep ran")
    return bodies[body]


def prepare_part(path: str, config: Config, cache_dir, out_dir: str, body: int | None = None,
                 sha256: str | None = None) -> dict:
    """Plan (writing plan.json) and decompose one part, the whole file or body ``body`` of it
    (runs in a worker). Never raises: returns ``{"error": None, "prepared": Prepared}`` or
    ``{"error": message}``."""
    try:
        import dataclasses

        from wiregrasp_batch.pipeline import prepare
        from wiregrasp_batch.reporting.results import write_plan

        def on_plan(b, plan):
            write_plan(out_dir, plan, path, b.file_sha256, config.to_dict(), b)

        t0 = time.perf_counter()
        part = None if body is None else _body_of(path, config, body, sha256)
        prep = prepare(path, config, cache_dir=cache_dir, on_plan=on_plan, body=part)
        # the plan's bitmaps stay in the worker: the driver needs only what it validates
        no_grasp = None if prep.plan.no_grasp is None else prep.plan.no_grasp.message
        return {"error": None, "prepared": dataclasses.replace(prep, plan=None),
                "no_grasp_reason": no_grasp, "prepare_s": time.perf_counter() - t0}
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
        no_grasp_summary,
        validation_rows,
        validation_summary,
        write_validation,
    )

    t0 = time.perf_counter()
    p = prep["prepared"]
    val = None if p.n_grasps == 0 else validate(p, config)
    ranking = None if val is None else rank(p, val, config)
    wall = time.perf_counter() - t0 + prep.get("prepare_s", 0.0)
    if val is None:  # no valid quadruple: a finished part with none to validate
        summary = no_grasp_summary(p.n_candidates, wall, config.sim, prep["no_grasp_reason"])
    else:
        summary = validation_summary(val, p.n_candidates, wall, config.sim, p.n_valid, ranking)
    body = p.body
    file_sha = sha256 if body is None else body.file_sha256
    write_validation(out_dir, val, summary, config.to_dict(), p.indices, path, file_sha, body,
                     ranking, config.trials.ranking_size)
    row = {"sha256": sha256, "params_hash": params_hash, "path": path, "status": "done",
           "body": body.name if body is not None and body.index is not None else None,
           "no_grasp_reason": summary["no_grasp_reason"],
           "error": None, "n_candidates": summary["n_candidates"],
           "n_combinations": summary["n_combinations"], "n_success": summary["n_success"],
           "n_fall": summary["n_fall"], "n_tilt": summary["n_tilt"],
           "n_unstable": summary["n_unstable"], "success_rate": summary["success_rate"],
           "backend": summary["backend"], "device": summary["device"], "wall_s": wall,
           "started_at": started_at, "finished_at": now(), "out_dir": out_dir,
           "summary_json": json.dumps(summary)}
    return row, [] if val is None else validation_rows(val, p.indices, ranking)


def error_row(job: Job, params_hash: str, message: str) -> dict:
    return {"sha256": job.sha256, "params_hash": params_hash, "path": job.path,
            "body": None if job.body is None else f"body_{job.body}",
            "status": "error", "error": message, "started_at": job.started_at or now(),
            "finished_at": now(), "out_dir": job.out_dir}


def run_part_remote(path, sha256, out_dir, config: Config, cache_dir, params_hash, started_at,
                    body=None):
    """Prepare + validate one part in one task (the Ray path). Never raises."""
    job = Job(path, sha256, out_dir, started_at, body=body)
    prep = prepare_part(path, config, cache_dir, out_dir, body, sha256)
    if prep["error"]:
        return error_row(job, params_hash, prep["error"]), []
    try:
        return validate_prepared(prep, config, out_dir, path, sha256, params_hash, started_at)
    except Exception as e:
        return error_row(job, params_hash, f"{type(e).__name__}: {e}"), []


def _file_parts(path: str, sha: str, config: Config, store: Store, params_hash: str) -> list:
    """(sha256, body index or None) of each part of a file: the whole file when it is done
    already (one body), is one body, or cannot be split (its error then comes from the
    worker)."""
    if config.plan.bodies == "merged" or store.status(sha, params_hash) == "done":
        return [(sha, None)]
    from wiregrasp_batch.pipeline import split_bodies

    try:
        bodies = split_bodies(path, config)
    except Exception:  # a bad file: the worker makes its error row
        return [(sha, None)]
    return [(b.sha256, b.index) for b in bodies]


def _status_line(row: dict, done: int, total: int) -> str:
    name = os.path.basename(row["path"]) + (f" {row['body']}" if row.get("body") else "")
    if row["status"] != "done":
        return f"[{done}/{total}] {name}: error: {row['error']}"
    if row.get("no_grasp_reason"):
        return f"[{done}/{total}] {name}: no grasp: {row['no_grasp_reason']}"
    return (f"[{done}/{total}] {name}: {row['n_combinations']} combinations, "
            f"{row['n_success']} success")


def run_sweep(inputs, out: str, config: Config, cache_dir=None, workers: int | None = None,
              retry_errors: bool = False, ray_address: str | None = None,
              progress=None) -> dict:
    """Run a sweep; returns {'done': n, 'failed': n, 'skipped': n, 'rows': [...]}.

    ``progress``: told after each part ('part' events of ``wiregrasp_batch.progress``); each
    part's outcome is also logged at INFO level."""
    os.makedirs(out, exist_ok=True)
    files = find_stl_files(inputs)
    store = Store(os.path.join(out, "results.sqlite"))
    params_hash = config.params_hash()
    jobs, seen, skipped, skipped_errors = [], {}, 0, 0
    for path in files:
        try:
            file_sha = file_sha256(path)
        except OSError as e:
            sha = hashlib.sha256(path.encode()).hexdigest()
            store.write_part(error_row(Job(path, sha, ""), params_hash,
                                       f"cannot read file ({e.strerror})"))
            continue
        for sha, body in _file_parts(path, file_sha, config, store, params_hash):
            store.add_path(sha, path)
            if sha in seen:  # same content: computed once
                seen[sha].copies += 1
                continue
            status = store.status(sha, params_hash)
            if status == "done" or (status == "error" and not retry_errors):
                seen[sha] = Job(path, sha, "")
                skipped += 1
                skipped_errors += status == "error"
                continue
            seen[sha] = Job(path, sha, part_dir(out, sha, path, body), body=body)
            jobs.append(seen[sha])
    rows = []

    def record(row, combos=()):
        store.write_part(row, combos)
        row["copies"] = seen[row["sha256"]].copies if row["sha256"] in seen else 1
        rows.append(row)
        log.info("%s", _status_line(row, len(rows), len(jobs)))
        emit(progress, "part", len(rows), len(jobs), label=os.path.basename(row["path"]))

    emit(progress, "part", 0, len(jobs))
    try:
        if ray_address is not None:
            _run_ray(jobs, config, cache_dir, params_hash, ray_address, record)
        else:
            _run_local(jobs, config, cache_dir, params_hash, workers, record)
    finally:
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
                                     job.out_dir, job.body, job.sha256)] = job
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
                                         params_hash, job.started_at, job.body)] = job
    while refs:
        ready, _ = ray.wait(list(refs), num_returns=1)
        for ref in ready:
            job = refs.pop(ref)
            try:
                row, combos = ray.get(ref)
            except Exception as e:  # the task's worker died
                row, combos = error_row(job, params_hash, f"Ray task failed: {e}"), []
            record(row, combos)
