"""On-disk cache of convex decompositions, keyed by mesh sha256 + parameters. Does file I/O."""

from __future__ import annotations

import logging
import os
import time

from wiregrasp_batch.files import write_atomic
from wiregrasp_batch.physics.decompose import (
    decompose_isolated,
    mesh_key,
    pieces_from_npz,
    pieces_to_npz,
)

log = logging.getLogger(__name__)


def default_cache_dir() -> str:
    """``$WIREGRASP_CACHE_DIR``, else ``$XDG_CACHE_HOME/wiregrasp_batch``, else ~/.cache/..."""
    env = os.environ.get("WIREGRASP_CACHE_DIR")
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "wiregrasp_batch")


def load_pieces(cache_dir: str, key: str, info: dict | None = None):
    """Cached pieces for ``key``, or None. A corrupt entry is removed and treated as a miss.

    ``info``, if given, receives ``compute_s``: how long the decomposition took when the entry
    was made, s (None for entries written before it was recorded).
    """
    path = os.path.join(cache_dir, "coacd", key + ".npz")
    if not os.path.exists(path):
        return None
    try:
        extra = {}
        pieces = pieces_from_npz(path, extra)
        if info is not None:
            info["compute_s"] = extra.get("compute_s")
        return pieces
    except Exception as e:  # truncated by a kill, or an old format
        log.warning("dropping unreadable cache entry %s (%s)", path, e)
        os.unlink(path)
        return None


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
    pieces = load_pieces(cache_dir, key, info)
    if pieces is not None:
        return pieces, True
    t0 = time.perf_counter()
    pieces = decompose_isolated(vertices, faces, threshold, max_hull_vertices, max_pieces,
                                on_progress=on_progress)
    compute_s = time.perf_counter() - t0
    if info is not None:
        info["compute_s"] = compute_s
    try:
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
