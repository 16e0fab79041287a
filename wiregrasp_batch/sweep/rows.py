"""A sweep's rows: one per part, done or failed, as the store keeps it and the sweep prints it,
and the sweep's result (its rows and counts)."""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass

from wiregrasp_batch.errors import InputError, OutputError
from wiregrasp_batch.files import as_text
from wiregrasp_batch.sweep.rate import sentence
from wiregrasp_batch.sweep.store import PART_COLUMNS, now


def error_message(e: BaseException, path: str | None = None) -> str:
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


@dataclass(frozen=True)
class PartRow:
    """One part's row: the columns of the store's ``parts`` table (``store.PART_COLUMNS``;
    see ``store.py``), and ``copies``, the bodies with its content the sweep found (printed,
    not stored)."""

    sha256: str
    params_hash: str
    path: str
    status: str  # 'done' | 'error'
    error: str | None = None
    n_candidates: int | None = None
    n_combinations: int | None = None
    n_success: int | None = None
    n_fall: int | None = None
    n_tilt: int | None = None
    n_unstable: int | None = None
    success_rate: float | None = None
    backend: str | None = None
    device: str | None = None
    wall_s: float | None = None
    started_at: str | None = None
    finished_at: str | None = None
    out_dir: str | None = None
    summary_json: str | None = None
    body: str | None = None  # 'body_K', None for a whole file
    no_grasp_reason: str | None = None
    best_grasp: int | None = None
    best_p_lower: float | None = None
    robust: int | None = None
    units: str | None = None
    orientation: str | None = None
    size_x_mm: float | None = None
    size_y_mm: float | None = None
    size_z_mm: float | None = None
    bed: str | None = None
    copies: int = 1

    @classmethod
    def done(cls, job, params_hash: str, outcome) -> PartRow:
        """The row of ``job`` (a ``jobs.Job``) validated into ``outcome``
        (``reporting.outcome.Outcome``)."""
        s, best = outcome.summary, outcome.best
        place = outcome.doc.get("placement") or {}
        size = place.get("size_mm") or (None, None, None)
        counts = ("n_candidates", "n_combinations", "n_success", "n_fall", "n_tilt",
                  "n_unstable", "success_rate", "backend", "device", "no_grasp_reason")
        return cls(sha256=job.sha256, params_hash=params_hash, path=job.path, status="done",
                   body=_body_name(job), **{k: s[k] for k in counts},
                   wall_s=s["wall_seconds"], started_at=job.started_at, finished_at=now(),
                   out_dir=job.out_dir, summary_json=json.dumps(s),
                   best_grasp=None if best is None else best["grasp"],
                   best_p_lower=None if best is None else best["p_lower"],
                   robust=None if best is None or best["robust"] is None
                   else int(best["robust"]), units=place.get("units"),
                   orientation=place.get("orientation"), size_x_mm=size[0],
                   size_y_mm=size[1], size_z_mm=size[2], bed=s.get("bed"))

    @classmethod
    def failed(cls, job, params_hash: str, message: str) -> PartRow:
        """The error row of ``job`` (a ``jobs.Job``)."""
        return cls(sha256=job.sha256, params_hash=params_hash, path=job.path,
                   body=_body_name(job), status="error", error=message,
                   started_at=job.started_at or now(), finished_at=now(),
                   out_dir=job.out_dir or None)

    def to_dict(self) -> dict:
        """The stored columns (``store.Store.write_part``'s row)."""
        return {c: getattr(self, c) for c in PART_COLUMNS}

    def replace(self, **changes) -> PartRow:
        return dataclasses.replace(self, **changes)

    @property
    def name(self) -> str:
        """The file's name, and the body's (``box.stl body_1``)."""
        return as_text(os.path.basename(self.path)) + (f" {self.body}" if self.body else "")

    def outcome(self, columns: bool = False) -> str:
        """What became of the part: its error, why it has no grasp, or its counts, as the
        sweep logs it (``4 combinations, 2 success``); with ``columns`` as the sweep's
        printed table has it (status, aligned counts, success rate, wall time, copies)."""
        copies = (f"  (x{self.copies}: identical bodies computed once)"
                  if columns and self.copies > 1 else "")
        if self.status != "done":
            return f"{'ERROR ' if columns else 'error:'} {self.error}"
        if self.no_grasp_reason:
            return f"{'done   ' if columns else ''}no grasp: {self.no_grasp_reason}{copies}"
        if not columns:
            return f"{self.n_combinations} combinations, {self.n_success} success"
        return (f"done   {self.n_combinations:>7} combinations  "
                f"{100 * (self.success_rate or 0):5.1f} % success  {self.wall_s:7.1f} s"
                f"{copies}")


def _body_name(job) -> str | None:
    return None if job.body is None else f"body_{job.body}"


@dataclass(frozen=True)
class SweepResult:
    """What a sweep did: the rows of the parts it computed (or failed) in this run, in the
    order they finished, and the parts it skipped.

    Attributes
    ----------
    files : int
        STL files found.
    rows : tuple of PartRow
    skipped : int
        Parts already in the store with these parameters (computed, or failed).
    skipped_errors : int
        Of those, the ones that failed (``--retry-errors`` retries them).
    rate : dict or None
        The run's rate, ``OUT/sweep.json``'s document (``rate.SweepRate.to_dict``; None: no
        file was found, nothing ran).
    """

    files: int
    rows: tuple = ()
    skipped: int = 0
    skipped_errors: int = 0
    rate: dict | None = None

    @property
    def done(self) -> int:
        return sum(r.status == "done" for r in self.rows)

    @property
    def failed(self) -> int:
        """Parts that did not finish in this run (files that could not be read included)."""
        return sum(r.status == "error" for r in self.rows)

    def lines(self, store: str) -> list:
        """The printed summary: the counts, a line per row (``store``: the store's path), then
        the rate where the run computed something."""
        tail = (f", {self.skipped_errors} of them failed earlier: --retry-errors retries them)"
                if self.skipped_errors else ")")
        lines = [f"sweep: {self.files} files, {self.done} done, {self.failed} failed, "
                 f"{self.skipped} skipped (already in {as_text(store)}" + tail]
        w = max((len(r.name) for r in self.rows), default=0)
        lines += [f"  {r.name:<{w}}  {r.outcome(columns=True)}" for r in self.rows]
        said = None if self.rate is None else sentence(self.rate)
        return lines + ([f"rate: {said}"] if said else [])
