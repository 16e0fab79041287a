"""What a sweep computes: the parts of its files, one job per content not done yet.

A file of several bodies gives one part per body, keyed by the body's own mesh hash, so that
identical copies (in one file or many) are computed once; a copy of an earlier body of its file
(turned or not) is that body's part. The driver splits each file once, here, and a job carries
the body it found: the worker plans it without reading the file apart from checking that it
still holds what was split. A file that cannot be read or split is an error row.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import traceback
from dataclasses import dataclass, field
from typing import NamedTuple

from wiregrasp_batch import pipeline
from wiregrasp_batch.errors import InputError
from wiregrasp_batch.files import as_text
from wiregrasp_batch.params import Config
from wiregrasp_batch.planning.loading import file_sha256
from wiregrasp_batch.sweep.rows import PartRow, error_message
from wiregrasp_batch.sweep.store import Store

log = logging.getLogger(__name__)

MAX_CHANGES = 2
"""A file found changed this many times while the sweep ran is an error row (it is still being
written); before, its parts are found again from what it holds then."""


class FileChangedError(Exception):
    """The file no longer holds the content a job was made for (it changed since the sweep
    hashed it)."""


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


def path_key(path: str) -> str:
    """The key of a file's row when its content is unknown (it cannot be read, or it kept
    changing): sha256 of its path, never a content hash."""
    return hashlib.sha256(os.fsencode(path)).hexdigest()


@dataclass
class Job:
    """One part to compute: its file, hash, result folder (absolute) and history.

    ``part`` is the body to plan as the driver split it (``pipeline.Body``; the whole file for
    a file of one body); None: the worker reads the file whole (``--bodies merged``)."""

    path: str
    sha256: str
    out_dir: str
    started_at: str = ""
    crashes: int = 0
    part: pipeline.Body | None = None
    copies: int = 1  # bodies with this mesh hash found in the sweep's files
    also: list = field(default_factory=list)  # the other bodies computed by this job
    changes: int = 0  # times the file was found changed and its parts found again

    @property
    def body(self) -> int | None:
        """The body's index in its file (None: the whole file)."""
        return None if self.part is None else self.part.index


class FilePart(NamedTuple):
    """One part of a file.

    Attributes
    ----------
    sha256 : str
        Its key: the body's mesh hash, or the file's content hash for the whole file.
    index : int or None
        The body computed for it (for a copy, the body it copies; None: the whole file).
    own : int or None
        The body of the file it stands for.
    body : pipeline.Body or None
        Body ``index`` as split (None: not split).
    problem : str or None
        Why the file cannot be split (the part is an error row).
    """

    sha256: str
    index: int | None
    own: int | None
    body: pipeline.Body | None = None
    problem: str | None = None


def file_parts(path: str, sha: str, config: Config, store: Store, params_hash: str) -> list:
    """The :class:`FilePart` of each part of a file: the whole file when it is done already
    (one body), is one body, or cannot be split (then with the problem). The hashes are
    those of what was read here (the file may have changed since ``sha``)."""
    if config.plan.bodies == "merged" or store.status(sha, params_hash) == "done":
        return [FilePart(sha, None, None)]
    try:
        bodies = pipeline.split_bodies(path, config)
    except Exception as e:  # isolation: a bad file is its own error row
        log.debug("splitting %s failed\n%s", path, traceback.format_exc())
        return [FilePart(sha, None, None, problem=error_message(e, path))]
    if len(bodies) == 1:
        return [FilePart(bodies[0].file_sha256, None, None, bodies[0])]
    first = [b if b.copy_of is None else bodies[b.copy_of] for b in bodies]
    return [FilePart(f.sha256, f.index, b.index, f) for f, b in zip(first, bodies, strict=True)]


@dataclass
class Work:
    """What a sweep has to do: the jobs, every part seen (sha256 -> Job), the error rows of
    the files that cannot be read or split, and the parts skipped (of them earlier failures).
    :meth:`add_file` adds a file's parts.

    Attributes
    ----------
    store : Store
    config : Config
    out : str
        The sweep folder, absolute.
    retry_errors : bool
        Compute again the parts that failed before.
    """

    store: Store
    config: Config
    out: str
    retry_errors: bool = False
    jobs: list = field(default_factory=list)
    seen: dict = field(default_factory=dict)
    failed: list = field(default_factory=list)
    skipped: int = 0
    skipped_errors: int = 0
    params_hash: str = field(init=False)

    def __post_init__(self):
        self.params_hash = self.config.params_hash()

    def add_file(self, path: str, problem: str | None = None, changes: int = 0) -> None:
        """The parts of one file to compute (one per content not done yet), or its error row
        when it cannot be read (``problem``: why it is not read at all). ``changes``: times
        the file was found changed before (its parts found again: those seen already are
        not counted as copies)."""
        try:
            if problem:
                raise InputError(path, problem)
            file_sha = file_sha256(path)
        except InputError as e:
            self.failed.append(PartRow.failed(Job(path, path_key(path), ""), self.params_hash,
                                              e.message))
            return
        for part in file_parts(path, file_sha, self.config, self.store, self.params_hash):
            self._add_part(path, part, changes)

    def _add_part(self, path: str, part: FilePart, changes: int) -> None:
        sha = part.sha256
        self.store.add_path(sha, path)
        if sha in self.seen:  # same content: computed once
            if changes == 0:  # a file found again was counted the first time
                self.seen[sha].copies += 1
                self.seen[sha].also.append({"path": as_text(path), "body": None
                                            if part.own is None else f"body_{part.own}"})
            return
        status = self.store.status(sha, self.params_hash)
        if status == "done" or (status == "error" and not self.retry_errors):
            self.seen[sha] = Job(path, sha, "")
            self.skipped += 1
            self.skipped_errors += status == "error"
            return
        job = Job(path, sha, part_dir(self.out, sha, path, self.params_hash, part.index),
                  part=part.body, changes=changes)
        self.seen[sha] = job
        if part.problem is None:
            self.jobs.append(job)
        else:
            self.failed.append(PartRow.failed(job, self.params_hash, part.problem))
