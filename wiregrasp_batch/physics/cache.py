"""On-disk cache of convex decompositions, keyed by mesh sha256 + parameters, and of the
pieces made true at the bed and the hooks (``colliders/``), keyed by those and the hooks. Does
file I/O.

An entry is only trusted once read and checked: it is opened as a regular file only
(non-blocking, without following a link, at most :data:`MAX_ENTRY_BYTES`: a FIFO cannot hang a
run nor a device fill its memory) and its pieces are checked (:func:`check_pieces`: finite, at
least one, faces on their vertices, within the part's bounds). Anything else is said in one
line and computed again (a regular file is replaced; a folder or FIFO there is left as it is,
and the pieces are not cached).
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import logging
import os
import stat
import time
import zipfile

import numpy as np

from wiregrasp_batch.files import write_atomic
from wiregrasp_batch.physics import colliders
from wiregrasp_batch.physics.decompose import (
    decompose_isolated,
    mesh_key,
    pieces_from_npz,
    pieces_to_npz,
)

log = logging.getLogger(__name__)

MAX_ENTRY_BYTES = 256 << 20
"""Largest cache entry read, bytes: 512 pieces of 256 vertices take under 4 MB."""

BOUNDS_TOLERANCE = 0.02
"""How far a cached piece may reach beyond the part's bounding box, as a share of the part's
largest extent (CoACD's pieces of the shipped parts stay within 1e-8 of it)."""

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


class EntryError(Exception):
    """A cache entry that cannot be used: why (``str``), and whether the cache may replace
    it (``replaceable``: a regular file or a link; not a folder or FIFO)."""

    def __init__(self, why: str, replaceable: bool = True):
        super().__init__(why)
        self.replaceable = replaceable


def default_cache_dir() -> str:
    """``$WIREGRASP_CACHE_DIR``, else ``$XDG_CACHE_HOME/wiregrasp_batch``, else ~/.cache/..."""
    env = os.environ.get("WIREGRASP_CACHE_DIR")
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "wiregrasp_batch")


def _entry_path(cache_dir: str, key: str) -> str:
    return os.path.join(cache_dir, "coacd", key + ".npz")


SEEDS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "seeds")
"""Decompositions shipped with the package (``seeds/coacd/<key>.npz``, as the cache stores
them): the example's (``examples/angle_block.stl`` laid flat at the defaults), so that the
README's first run does not wait a minute for CoACD. Read only; a hit is copied into the
cache."""


def _seeded(key: str, info: dict, bounds):
    """The shipped pieces for ``key`` (:data:`SEEDS`, read as a cache entry is), or None:
    none shipped, or not usable (said in one line)."""
    try:
        return load_pieces(SEEDS, key, info, bounds, read_only=True)
    except EntryError as e:
        log.warning("the shipped decomposition %s: %s; computed instead", _entry_path(SEEDS, key),
                    e)
        return None


def read_entry(path: str) -> bytes | None:
    """The bytes of the cache entry ``path`` (None: there is none), read as a regular file.

    Raises
    ------
    EntryError
        Not a regular file (a folder, FIFO, device, link), too large, or unreadable.
    """
    flags = (os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0)
             | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOCTTY", 0))
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        return None
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise EntryError("a symbolic link, not a regular file") from None
        if e.errno == errno.EISDIR:
            raise EntryError("a folder, not a regular file", replaceable=False) from None
        raise EntryError(f"unreadable ({e.strerror})", replaceable=False) from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        what = next((w for test, w in _KINDS if test(st.st_mode)), "something else")
        raise EntryError(f"{what}, not a regular file", replaceable=False)
    with os.fdopen(fd, "rb") as f:
        if st.st_size > MAX_ENTRY_BYTES:
            raise EntryError(f"{st.st_size} bytes, more than the {MAX_ENTRY_BYTES} of any "
                             f"entry")
        try:
            return f.read(MAX_ENTRY_BYTES + 1)
        except OSError as e:
            raise EntryError(f"unreadable ({e.strerror})") from None


def check_pieces(pieces, bounds=None) -> None:
    """Refuse convex pieces that cannot be the part's.

    Parameters
    ----------
    pieces : list of ((n, 3) float, (m, 3) int)
    bounds : (2, 3) float, optional
        The part's bounding box, m: every piece must lie within it, grown by
        :data:`BOUNDS_TOLERANCE` of its largest extent.

    Raises
    ------
    EntryError
        No piece, a piece with too few vertices or NaN/Inf ones, faces that are not
        (m, 3) indices of its vertices, or one that reaches beyond the bounds.
    """
    if not pieces:
        raise EntryError("holds no convex piece")
    for k, (v, f) in enumerate(pieces):
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise EntryError(f"piece {k} has {len(v)} vertices of shape {v.shape}, not a solid")
        if not np.all(np.isfinite(v)):
            raise EntryError(f"piece {k} has NaN or infinite vertices")
        if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(v))):
            raise EntryError(f"piece {k} has faces on vertices it lacks")
    if bounds is None:
        return
    lo, hi = np.asarray(bounds, np.float64)
    tol = BOUNDS_TOLERANCE * float(np.max(hi - lo))
    for k, (v, _) in enumerate(pieces):
        beyond = float(max(np.max(lo - v.min(axis=0)), np.max(v.max(axis=0) - hi)))
        if beyond > tol:
            raise EntryError(f"piece {k} reaches {beyond:.3g} m beyond the part's bounds (more "
                           f"than {tol:.3g} m)")


def load_pieces(cache_dir: str, key: str, info: dict | None = None, bounds=None,
                read_only: bool = False):
    """Cached pieces for ``key``, or None (a miss).

    ``info``, if given, receives ``compute_s``: how long the decomposition took when the entry
    was made, s (None for entries written before it was recorded). ``bounds``: the part's
    bounding box (2, 3), m, that the pieces must lie in (:func:`check_pieces`).

    Raises
    ------
    EntryError
        The entry cannot be used (see :func:`read_entry`, :func:`check_pieces`): a regular
        file is removed first, unless ``read_only`` (:data:`SEEDS`).
    """
    path = _entry_path(cache_dir, key)
    data = read_entry(path)
    if data is None:
        return None
    try:
        if not data.startswith((b"PK\x03\x04", b"PK\x05\x06")):
            raise EntryError("not an .npz file")
        extra = {}
        try:
            pieces = pieces_from_npz(data, extra)
        except (ValueError, KeyError, OSError, EOFError, zipfile.BadZipFile) as e:
            raise EntryError(f"unreadable ({e})") from None
        check_pieces(pieces, bounds)
    except EntryError:
        if not read_only:
            os.unlink(path)  # a regular file of the cache's: the computed entry replaces it
        raise
    if info is not None:
        info["compute_s"] = extra.get("compute_s")
    return pieces


def save_pieces(cache_dir: str, key: str, pieces, compute_s: float | None = None) -> str:
    """Store pieces atomically (``files.write_atomic``); returns the path.

    ``compute_s``: the decomposition's wall time, s, kept with the entry (reported by bench).
    """
    extra = {} if compute_s is None else {"compute_s": float(compute_s)}
    path = os.path.join(cache_dir, "coacd", key + ".npz")
    write_atomic(path, pieces_to_npz(pieces, **extra))
    return path


def decompose_cached(vertices, faces, threshold, max_hull_vertices, max_pieces=32,
                     cache_dir=None, info: dict | None = None, on_progress=None):
    """Convex pieces from the cache, or computed with CoACD and stored.

    Returns (pieces, hit: bool). ``info``, if given, receives ``compute_s``: the CoACD wall
    time, s, of this call or, on a hit, of the call that made the entry (None if unknown).
    ``on_progress``: told CoACD's search step by step, in words
    (``decompose.search_progress``).
    """
    key = mesh_key(vertices, faces, threshold, max_hull_vertices, max_pieces)
    cache_dir = cache_dir or default_cache_dir()
    v = np.asarray(vertices, np.float64)
    store = True
    try:
        pieces = load_pieces(cache_dir, key, info, bounds=(v.min(axis=0), v.max(axis=0)))
    except EntryError as e:
        store = e.replaceable
        log.warning("the decomposition cache entry %s: %s; %s", _entry_path(cache_dir, key), e,
                    "dropped, computed again" if store else
                    "left as it is, computed again and not cached")
        pieces = None
    if pieces is not None:
        return pieces, True
    shipped = {}
    seeded = _seeded(key, shipped, (v.min(axis=0), v.max(axis=0))) if store else None
    if seeded is not None:
        if info is not None:
            info.update(shipped)
        try:
            save_pieces(cache_dir, key, seeded, shipped.get("compute_s"))
        except OSError as e:
            log.warning("could not write the decomposition cache in %s (%s)", cache_dir, e)
        return seeded, True
    t0 = time.perf_counter()
    pieces = decompose_isolated(vertices, faces, threshold, max_hull_vertices, max_pieces,
                                on_progress=on_progress)
    compute_s = time.perf_counter() - t0
    if info is not None:
        info["compute_s"] = compute_s
    try:
        if store:
            save_pieces(cache_dir, key, pieces, compute_s)
    except OSError as e:
        log.warning("could not write the decomposition cache in %s (%s)", cache_dir, e)
    return pieces, False


def decompose_part(part, scene, cache_dir=None, info: dict | None = None, on_progress=None):
    """A part's convex pieces at the scene's CoACD settings, through the cache.

    Parameters
    ----------
    part : planning.part.Part
        The metric part (its ``vertices``, m, and ``faces``).
    scene : params.SceneParams
        ``coacd_threshold``, ``max_hull_vertices`` and ``max_pieces`` are used.

    Returns (pieces, hit) as :func:`decompose_cached` (``on_progress`` too).
    """
    return decompose_cached(part.vertices, part.faces, scene.coacd_threshold,
                            scene.max_hull_vertices, scene.max_pieces, cache_dir, info,
                            on_progress)


COLLIDERS_VERSION = 1
"""Bumped when ``physics.colliders`` computes different pieces from the same input (the key
then changes, and old entries are not read)."""


def colliders_key(part, pieces, hooks, scene) -> str:
    """The key of a part's pieces made true: the part's mesh, its pieces, the hooks checked
    (positions, directions, geometry) and the settings the result depends on."""
    h = hashlib.sha256()
    for a in (part.vertices, part.faces):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
    for v, f in pieces:
        h.update(np.ascontiguousarray(v, np.float64).tobytes())
        h.update(np.ascontiguousarray(f, np.int64).tobytes())
    h.update(hooks.key_bytes())
    h.update(f"colliders|{COLLIDERS_VERSION}|{scene.collider_tolerance_mm:.9g}|"
             f"{scene.bed_tolerance_mm:.9g}|{scene.refine_pieces}|"
             f"{scene.max_hull_vertices}".encode())
    return h.hexdigest()


def true_colliders(part, pieces, hooks, scene, cache_dir=None):
    """The part's pieces checked and made true at the bed and the hooks
    (``colliders.make_true``), through the cache.

    Parameters
    ----------
    part : planning.part.Part
    pieces : list of (verts (k, 3), faces (j, 3))
        Its convex pieces, m (CoACD's, :func:`decompose_part`).
    hooks : colliders.Hooks
    scene : params.SceneParams
        The tolerances and caps.

    Returns
    -------
    (colliders.Colliders, hit: bool)
        A result that its time cap stopped is not stored (a later run may finish it).
    """
    cache_dir = cache_dir or default_cache_dir()
    key = colliders_key(part, pieces, hooks, scene)
    path = os.path.join(cache_dir, "colliders", key + ".npz")
    v = np.asarray(part.vertices, np.float64)
    found = _load_colliders(path, (v.min(axis=0), v.max(axis=0)))
    if found is not None:
        return found, True
    result = colliders.make_true(part.vertices, part.faces, pieces, hooks,
                                 scene.collider_tolerance_mm * 1e-3,
                                 scene.bed_tolerance_mm * 1e-3, scene.refine_pieces,
                                 scene.refine_s, scene.max_hull_vertices)
    if not result.refinement.timed_out:
        report = json.dumps(colliders.colliders_to_dict(result)).encode()
        try:
            write_atomic(path, _colliders_npz(result.pieces, report))
        except OSError as e:
            log.warning("could not write the colliders cache in %s (%s)", cache_dir, e)
    return result, False


def _colliders_npz(pieces, report: bytes) -> bytes:
    arrays = {"n": np.array(len(pieces)), "report": np.frombuffer(report, np.uint8)}
    for i, (v, f) in enumerate(pieces):
        arrays[f"v{i}"], arrays[f"f{i}"] = v, f
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _load_colliders(path: str, bounds=None):
    """The cached Colliders at ``path``, or None (absent; unusable: said in one line, a regular
    file removed). Read as the decomposition's entries are (:func:`read_entry`,
    :func:`check_pieces` within ``bounds``)."""
    try:
        data = read_entry(path)
        if data is None:
            return None
        try:
            with np.load(io.BytesIO(data)) as z:
                pieces = [(z[f"v{i}"].astype(np.float64), z[f"f{i}"].astype(np.int32))
                          for i in range(int(z["n"]))]
                report = json.loads(z["report"].tobytes().decode())
            check_pieces(pieces, bounds)
            return colliders.colliders_from_dict(report, pieces)
        except EntryError:
            raise
        except Exception as e:  # truncated by a kill, an old format, not an .npz
            raise EntryError(f"unreadable ({e})") from None
    except EntryError as e:
        log.warning("the colliders cache entry %s: %s; %s", path, e,
                    "dropped, computed again" if e.replaceable else "left as it is, computed "
                    "again")
        if e.replaceable and os.path.lexists(path) and not os.path.isdir(path):
            os.unlink(path)
        return None
