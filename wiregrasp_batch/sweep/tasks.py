"""The work of one part of a sweep: what a worker runs (:func:`prepare_part`: plan, write
plan.json, decompose; :func:`prepare_remote` as a Ray task), and what the validating worker
runs on its answer (:func:`finish_part`: validate, rank, write, make the row: the driver
locally, a GPU task on Ray). None of them raises: a failure is the part's error row.

Content addressing holds end to end: a job's part is what the driver read and split, and the
worker first checks that the file still holds that content; a file changed since is found
again from its new content (``jobs.MAX_CHANGES`` times, then an error row keyed by its path),
so no row, folder or result ever carries a hash of content that was not the one computed.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
import traceback
from dataclasses import dataclass, field

from wiregrasp_batch import pipeline
from wiregrasp_batch.files import make_dir
from wiregrasp_batch.params import Config
from wiregrasp_batch.physics import backends
from wiregrasp_batch.planning.loading import file_sha256
from wiregrasp_batch.reporting import outcome
from wiregrasp_batch.reporting.results import write_plan
from wiregrasp_batch.sweep.jobs import FileChangedError, Job
from wiregrasp_batch.sweep.rate import PartCost
from wiregrasp_batch.sweep.rows import PartRow, error_message

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Ready:
    """A worker's answer for one part: the part prepared, or why not.

    Attributes
    ----------
    prepared : pipeline.Prepared or None
        Without its plan (the plan's bitmaps stay in the worker: the driver needs only what
        it validates).
    no_grasp_reason : str or None
        The plan's reason for having no grasp.
    prepare_s : float
        Seconds the worker took.
    error : str or None
        The part's error message (nothing prepared).
    changed : bool
        The file no longer holds the job's content (nothing written).
    """

    prepared: pipeline.Prepared | None = None
    no_grasp_reason: str | None = None
    prepare_s: float = 0.0
    error: str | None = None
    changed: bool = False


def _part_to_plan(path: str, config: Config, body, sha256: str) -> pipeline.Body:
    """The part a job plans: ``body`` as the driver split it (the file must still hold the
    content it was split from), or with none the whole file read here (``--bodies merged``:
    its content hash must be ``sha256``).

    Raises
    ------
    FileChangedError
        The file holds other content than the job was made for.
    """
    if body is None:
        whole = pipeline.split_bodies(path, config)[0]  # merged: the file is one part
        if whole.file_sha256 != sha256:
            raise FileChangedError(path)
        return whole
    if file_sha256(path) != body.file_sha256:
        raise FileChangedError(path)
    return body


def prepare_part(path: str, config: Config, cache_dir, out_dir: str, body=None,
                 sha256: str | None = None) -> Ready:
    """Plan (writing plan.json) and decompose one part of a file, ``body`` (a
    ``pipeline.Body``) or with None the whole file (runs in a worker). Never raises."""
    t0 = time.perf_counter()
    try:
        part = _part_to_plan(path, config, body, sha256)
        make_dir(out_dir, os.path.dirname(os.path.dirname(out_dir)))  # OUT/parts/<name>
        prep = pipeline.planned(path, config, part)
        write_plan(out_dir, prep.plan, path, prep.body.file_sha256, config.to_dict(), prep.body)
        prep = pipeline.make_ready(prep, config, cache_dir)
        no_grasp = None if prep.plan.no_grasp is None else prep.plan.no_grasp.message
        return Ready(prepared=dataclasses.replace(prep, plan=None), no_grasp_reason=no_grasp,
                     prepare_s=time.perf_counter() - t0)
    except FileChangedError:
        return Ready(error="the file changed while the sweep ran", changed=True,
                     prepare_s=time.perf_counter() - t0)
    except Exception as e:  # isolation: every failure becomes this part's error row
        log.debug("prepare failed for %s\n%s", path, traceback.format_exc())
        return Ready(error=error_message(e, path), prepare_s=time.perf_counter() - t0)


def start_validation(config: Config) -> None:
    """What the validating worker does while the first parts are prepared: start the
    validation's backend (on a Warp device: Warp started, mujoco_warp and the lift's kernels'
    module imported), which the first validation would otherwise wait for; nothing for MuJoCo
    C. Never raises: a backend that cannot start says so in the parts' rows."""
    try:
        backend = backends.resolve_backend(config.sim.backend)
        if backend != "mujoco":
            from wiregrasp_batch.physics.warp_batch import resolve_device

            resolve_device(backend)
    except Exception:  # the validations meet it again, each its own error row
        log.debug("the validation's backend did not start\n%s", traceback.format_exc())


@dataclass(frozen=True)
class Finished:
    """A part finished by the validating worker.

    Attributes
    ----------
    row : rows.PartRow or None
        Its row (done, or its error); None: its file changed (its parts are to be found
        again).
    combinations : list
        Its combinations (results.json's ``combinations``).
    cost : rate.PartCost
        What it cost the worker that prepared it and the validating worker.
    """

    row: PartRow | None
    combinations: list = field(default_factory=list)
    cost: PartCost = field(default_factory=PartCost)


def prepare_remote(path: str, config: Config, cache_dir, out_dir: str, body=None,
                   sha256: str | None = None):
    """:func:`prepare_part` as a Ray task of two returns: (None, the answer) for a part
    prepared, whose answer stays in Ray's object store for the validating task, else (the
    answer, the answer), small, for the driver to take (an error, a changed file)."""
    ready = prepare_part(path, config, cache_dir, out_dir, body, sha256)
    return (None if ready.prepared is not None else ready), ready


def finish_part(job: Job, ready: Ready, config: Config, params_hash: str,
                cache_dir=None) -> Finished:
    """Validate, rank and write a prepared part: its row and combinations (results.json's
    ``combinations``), the error row of a part that failed, or no row when its file changed
    (its parts are to be found again), with what it cost. Never raises."""
    t0 = time.perf_counter()
    if ready.changed:
        return Finished(None)
    if ready.error:
        return Finished(PartRow.failed(job, params_hash, ready.error),
                        cost=PartCost(prepare_s=ready.prepare_s))
    try:
        out = outcome.validate_and_write(ready.prepared, config, job.out_dir, job.path,
                                         time.perf_counter() - ready.prepare_s,
                                         cache_dir=cache_dir,
                                         no_grasp_reason=ready.no_grasp_reason)
    except Exception as e:  # isolation: a simulation failure is this part's error
        log.debug("validation failed for %s\n%s", job.path, traceback.format_exc())
        return Finished(PartRow.failed(job, params_hash, error_message(e, job.path)),
                        cost=PartCost(prepare_s=ready.prepare_s,
                                      busy_s=time.perf_counter() - t0))
    return Finished(PartRow.done(job, params_hash, out), out.doc["combinations"],
                    PartCost.of(out, ready, time.perf_counter() - t0))
