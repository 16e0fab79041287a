"""On-disk cache of convex decompositions, keyed by mesh sha256 + parameters. Does file I/O."""

from __future__ import annotations

import logging
import os
import tempfile

import numpy as np

log = logging.getLogger(__name__)


def default_cache_dir() -> str:
    """``$WIREGRASP_CACHE_DIR``, else ``$XDG_CACHE_HOME/wiregrasp_batch``, else ~/.cache/..."""
    env = os.environ.get("WIREGRASP_CACHE_DIR")
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "wiregrasp_batch")


def load_pieces(cache_dir: str, key: str):
    """Cached pieces for ``key``, or None. A corrupt entry is removed and treated as a miss."""
    path = os.path.join(cache_dir, "coacd", key + ".npz")
    if not os.path.exists(path):
        return None
    try:
        with np.load(path) as z:
            n = int(z["n"])
            return [(z[f"v{i}"].astype(np.float64), z[f"f{i}"].astype(np.int32)) for i in range(n)]
    except Exception as e:  # truncated by a kill, or an old format
        log.warning("dropping unreadable cache entry %s (%s)", path, e)
        os.unlink(path)
        return None


def save_pieces(cache_dir: str, key: str, pieces) -> str:
    """Store pieces atomically (temporary file + rename); returns the path."""
    d = os.path.join(cache_dir, "coacd")
    os.makedirs(d, exist_ok=True)
    arrays = {"n": np.array(len(pieces))}
    for i, (v, f) in enumerate(pieces):
        arrays[f"v{i}"] = v
        arrays[f"f{i}"] = f
    fd, tmp = tempfile.mkstemp(dir=d, suffix=".npz")
    os.close(fd)
    np.savez(tmp, **arrays)
    path = os.path.join(d, key + ".npz")
    os.replace(tmp, path)
    return path


def decompose_cached(vertices, faces, threshold, max_hull_vertices, max_pieces=32,
                     cache_dir=None):
    """Convex pieces from the cache, or computed with CoACD and stored.

    Returns (pieces, hit: bool).
    """
    from wiregrasp_batch.decompose import decompose_isolated, mesh_key

    key = mesh_key(vertices, faces, threshold, max_hull_vertices, max_pieces)
    cache_dir = cache_dir or default_cache_dir()
    pieces = load_pieces(cache_dir, key)
    if pieces is not None:
        return pieces, True
    pieces = decompose_isolated(vertices, faces, threshold, max_hull_vertices, max_pieces)
    try:
        save_pieces(cache_dir, key, pieces)
    except OSError as e:
        log.warning("could not write the decomposition cache in %s (%s)", cache_dir, e)
    return pieces, False
