"""A prepared part to its written results, the one flow of ``run``, ``validate`` and the sweep:
validate its grasps, rank them, summarise and write results.json and the files beside it."""

from __future__ import annotations

import time
from dataclasses import dataclass

from wiregrasp_batch import pipeline
from wiregrasp_batch.params import Config
from wiregrasp_batch.reporting.colliders import all_inside_reason
from wiregrasp_batch.reporting.results import (
    no_grasp_summary,
    validation_summary,
    write_validation,
)


@dataclass(frozen=True)
class Outcome:
    """A part's results as written.

    Attributes
    ----------
    doc : dict
        results.json's document (its ``summary``, ``best``, ``combinations``, ...).
    validation : physics.validate.Validation or None
        The nominal lifts (None: the part had no grasp to validate).
    ranking : pipeline.Ranking or None
        The trials (None: nothing validated, or ``--trials 0``).
    """

    doc: dict
    validation: object
    ranking: object

    @property
    def summary(self) -> dict:
        return self.doc["summary"]

    @property
    def best(self) -> dict | None:
        """results.json's ``best``: the grasp to send, or None."""
        return self.doc["best"]


def validate_and_write(prep: pipeline.Prepared, config: Config, out_dir: str, part_path: str,
                       started_s: float, *, cache_dir=None, progress=None, every: bool = False,
                       notes=(), no_grasp_reason: str | None = None) -> Outcome:
    """Validate ``prep``'s grasps, rank them and write the part's results into ``out_dir``.

    A part without a grasp to validate gets an empty result with its reason.

    Parameters
    ----------
    prep : pipeline.Prepared
        The part, planned (or given its grasps) and decomposed.
    config : Config
    out_dir : str
        The part's output folder (exists).
    part_path : str
        The STL file (results.json's ``part``).
    started_s : float
        ``time.perf_counter()`` when the part's work began (its planning included): the
        summary's ``wall_seconds`` run from there.
    cache_dir : str, optional
        Decomposition cache.
    progress : callable(ProgressEvent), optional
        Told of the lifts and the trials.
    every : bool
        Rank every grasp (``validate``), else the nominal successes (``pipeline.rank``).
    notes : sequence of str
        Put first among the summary's notes.
    no_grasp_reason : str, optional
        Why there is no grasp, for a part whose plan was dropped (default: the plan's).
    """
    body = prep.body
    sha = prep.sha256 if body is None else body.file_sha256
    val = ranking = None
    if prep.n_grasps == 0:
        reason = (all_inside_reason(prep) or no_grasp_reason or prep.plan.no_grasp.message)
        summary = no_grasp_summary(prep, time.perf_counter() - started_s, config, reason)
    else:
        val = pipeline.validate(prep, config, cache_dir=cache_dir, progress=progress)
        ranking = pipeline.rank(prep, val, config, cache_dir=cache_dir, every=every,
                                progress=progress)
        summary = validation_summary(val, prep, time.perf_counter() - started_s, config,
                                     ranking)
    summary["notes"] = [*notes, *summary["notes"]]
    doc = write_validation(out_dir, val, summary, config, prep, part_path, sha, body, ranking)
    return Outcome(doc=doc, validation=val, ranking=ranking)
