"""A sweep's own rate: parts per hour, grasps per second of validation, and how much of the
wall time the validating worker (the GPU, or the driver's cores) spent validating, as the
printed summary says it and ``OUT/sweep.json`` keeps it (``docs/schema/sweep.schema.json``).

Each part's costs are measured where it ran (:class:`PartCost`); :class:`SweepRate` adds them
up over one run of the sweep (the parts it computed, not those it skipped) and writes
``OUT/sweep.json`` after every part, so that a sweep killed at any moment leaves the figures
of the parts it stored, and once more at the end (``finished_at`` set).
"""

from __future__ import annotations

import json
import math
import os
import stat
import time
from dataclasses import dataclass, field

from wiregrasp_batch.errors import OutputError
from wiregrasp_batch.files import write_json_atomic
from wiregrasp_batch.sweep.store import now
from wiregrasp_batch.versions import versions

RATE_NAME = "sweep.json"
"""The file in OUT holding the rate of the sweep's last run."""

SCHEMA_VERSION = 1


@dataclass(frozen=True)
class PartCost:
    """What one part cost the sweep.

    Attributes
    ----------
    prepare_s : float
        The worker's seconds on it: the plan, the convex pieces and making them true.
    decompose_s : float
        Of them, the convex pieces' (CoACD or the cache) and the colliders'.
    decomposed : bool
        Whether its convex pieces were computed (CoACD, or a convex part's own hull): they
        were not in the cache.
    busy_s : float
        The validating worker's seconds on it: the lifts, the trials, its results written
        (and, where the driver validates, stored).
    validate_s : float
        Of them, the nominal lifts' (their scene and simulation, the kernels' load on the first
        Warp part included).
    rank_s : float
        Of them, the trials'.
    grasps : int
        Grasps lifted (the nominal lifts).
    trial_lifts : int
        Trial lifts of the ranking.
    backend, device : str or None
        The nominal lifts' backend and device.
    """

    prepare_s: float = 0.0
    decompose_s: float = 0.0
    decomposed: bool = False
    busy_s: float = 0.0
    validate_s: float = 0.0
    rank_s: float = 0.0
    grasps: int = 0
    trial_lifts: int = 0
    backend: str | None = None
    device: str | None = None

    @classmethod
    def of(cls, outcome, ready, busy_s: float) -> PartCost:
        """The cost of a part validated into ``outcome`` (``reporting.outcome.Outcome``) from
        the worker's answer ``ready`` (``tasks.Ready``) in ``busy_s`` seconds."""
        prep = ready.prepared
        timings = prep.timings_s if prep is not None else {}
        pieces_s = timings.get("decompose", 0.0) + timings.get("colliders", 0.0)
        decomposed = (prep is not None and prep.pieces is not None
                      and not prep.decomposition_cached)
        val, ranking = outcome.validation, outcome.ranking
        if val is None:
            return cls(prepare_s=ready.prepare_s, decompose_s=pieces_s, decomposed=decomposed,
                       busy_s=busy_s)
        t = val.timings_s
        return cls(prepare_s=ready.prepare_s, decompose_s=pieces_s, decomposed=decomposed,
                   busy_s=busy_s, validate_s=t.get("scene", 0.0) + t.get("simulate", 0.0),
                   rank_s=0.0 if ranking is None else ranking.wall_s,
                   grasps=len(val.result.code),
                   trial_lifts=0 if ranking is None else ranking.n_lifts,
                   backend=val.backend, device=val.device)


@dataclass
class SweepRate:
    """The figures of one run of a sweep, added up part by part (:meth:`add`).

    Attributes
    ----------
    out : str
        The sweep folder (``OUT/sweep.json`` is written there).
    params_hash : str
        The sweep's parameters (the store's ``params_hash``).
    workers : int
        Processes preparing parts (local workers, or Ray's CPU slots).
    ahead : int or None
        Prepared parts that may wait for the validation (``--ahead``; None on Ray).
    validators : int
        Validating workers running at once (1 locally: the driver; Ray: its GPUs, or CPUs).
    where : str
        'local' or 'ray'.
    """

    out: str
    params_hash: str = ""
    workers: int = 0
    ahead: int | None = None
    validators: int = 1
    where: str = "local"
    started_at: str = field(default_factory=now)
    t0: float = field(default_factory=time.perf_counter)
    done: int = 0
    failed: int = 0
    skipped: int = 0
    costs: list = field(default_factory=list)
    made_with: dict = field(default_factory=versions)

    def add(self, status: str, cost: PartCost | None = None) -> None:
        """One part recorded: 'done' or 'error', with its cost (None: nothing was computed,
        a file that could not be read)."""
        if status == "done":
            self.done += 1
        else:
            self.failed += 1
        if cost is not None:
            self.costs.append(cost)

    def to_dict(self, finished: bool = False) -> dict:
        """``OUT/sweep.json``'s document (``docs/schema/sweep.schema.json``); ``finished``:
        the run is over (``finished_at`` set, else null)."""
        wall = time.perf_counter() - self.t0
        c = self.costs
        validate = sum(x.validate_s for x in c)
        rank = sum(x.rank_s for x in c)
        busy = sum(x.busy_s for x in c)
        grasps = sum(x.grasps for x in c)
        lifts = sum(x.trial_lifts for x in c)
        slots = wall * max(1, self.validators)
        return {
            "schema_version": SCHEMA_VERSION,
            "started_at": self.started_at, "finished_at": now() if finished else None,
            "params_hash": self.params_hash, "versions": self.made_with,
            "where": self.where, "workers": self.workers, "ahead": self.ahead,
            "validators": self.validators,
            "wall_seconds": _r(wall), "parts_done": self.done, "parts_failed": self.failed,
            "parts_skipped": self.skipped,
            "parts_per_hour": _r(3600.0 * self.done / wall) if wall > 0 else None,
            "grasps": grasps, "trial_lifts": lifts,
            "validate_seconds": _r(validate), "rank_seconds": _r(rank),
            "grasps_per_s": _r(grasps / validate) if validate > 0 else None,
            "lifts_per_s": _r((grasps + lifts) / (validate + rank)) if validate + rank > 0
            else None,
            "busy_seconds": _r(busy),
            "validating_share": _r((validate + rank) / slots) if slots > 0 else None,
            "busy_share": _r(busy / slots) if slots > 0 else None,
            "prepare_seconds": _r(sum(x.prepare_s for x in c)),
            "decompose_seconds": _r(sum(x.decompose_s for x in c)),
            "parts_decomposed": sum(x.decomposed for x in c),
            "backends": sorted({x.backend for x in c if x.backend}),
            "devices": sorted({x.device for x in c if x.device}),
        }

    def write(self, finished: bool = False) -> dict:
        """Write ``OUT/sweep.json`` (atomically); returns its document.

        Raises
        ------
        OutputError
            It cannot be written (a full disk): named, with the system's reason.
        """
        doc = self.to_dict(finished)
        path = os.path.join(self.out, RATE_NAME)
        try:
            write_json_atomic(path, doc)
        except OSError as e:
            raise OutputError(path, f"cannot write ({e.strerror})") from None
        return doc


def _r(x: float) -> float:
    return float(f"{x:.4g}") if abs(x) >= 1000 else round(float(x), 4)


def sentence(doc: dict) -> str | None:
    """The rate in words (the summary's last line, the report's), from ``OUT/sweep.json``'s
    document (any of its figures may be missing); None when the run computed nothing."""
    done, failed = doc.get("parts_done") or 0, doc.get("parts_failed") or 0
    if not done + failed:
        return None
    bits = [f"{_n(done, 'part')} done in {doc.get('wall_seconds') or 0:.1f} s "
            f"({_fmt(doc.get('parts_per_hour'))} parts/h)"]
    if doc.get("grasps"):
        bits.append(f"{_n(doc['grasps'], 'grasp')} lifted at {_fmt(doc.get('grasps_per_s'))} "
                    f"grasps/s of validation, {_n(doc.get('trial_lifts') or 0, 'trial lift')} "
                    f"({_fmt(doc.get('lifts_per_s'))} lifts/s in all)")
    n = doc.get("validators") or 1
    who = "the validating worker" if n == 1 else f"{n} validating workers"
    if doc.get("validating_share") is not None:
        bits.append(f"{who} validated {100 * doc['validating_share']:.0f} % of the wall time, "
                    f"busy {100 * (doc.get('busy_share') or 0):.0f} % with the results written")
    if doc.get("workers"):
        how = "preparing" if doc.get("ahead") == 0 else "preparing ahead"
        bits.append(f"{_n(doc['workers'], 'worker')} {how}, "
                    f"{_n(doc.get('parts_decomposed') or 0, 'part')} decomposed (not from the "
                    f"cache)")
    return "; ".join(bits)


def _n(k: int, what: str) -> str:
    return f"{k:,} {what}{'' if k == 1 else 's'}"


def _fmt(x) -> str:
    if x is None:
        return "-"
    return f"{x:,.0f}" if x >= 100 else f"{x:.3g}"


_NUMBERS = ("wall_seconds", "parts_done", "parts_failed", "parts_per_hour", "grasps",
            "trial_lifts", "grasps_per_s", "lifts_per_s", "validating_share", "busy_share",
            "workers", "ahead", "validators", "parts_decomposed", "prepare_seconds")


def read_rate(out: str, max_bytes: int = 1 << 20) -> dict | None:
    """``OUT/sweep.json``'s figures for the report, trusting nothing: a plain file (not a
    link, a FIFO or a device) under ``max_bytes``, a JSON object whose figures are finite
    numbers (the others left out); None where there is no such file."""
    path = os.path.join(out, RATE_NAME)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0)
                     | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_size > max_bytes:
            return None
        with os.fdopen(os.dup(fd), "rb") as f:
            doc = json.loads(f.read(max_bytes).decode("utf-8"))
    except (OSError, ValueError):
        return None
    finally:
        os.close(fd)
    if not isinstance(doc, dict):
        return None
    return {k: doc[k] for k in _NUMBERS if _finite(doc.get(k))}


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
        and v >= 0
