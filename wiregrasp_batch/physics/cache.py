"""On-disk cache of convex decompositions, keyed by mesh sha256 + parameters, and of the
pieces made true at the bed and the hooks (``colliders/``), keyed by those and the hooks. Does
file I/O."""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import time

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
                     cache_dir=None, info: dict | None = None):
    """Convex pieces from the cache, or computed with CoACD and stored.

    Returns (pieces, hit: bool). ``info``, if given, receives ``compute_s``: the CoACD wall
    time, s, of this call or, on a hit, of the call that made the entry (None if unknown).
    """
    key = mesh_key(vertices, faces, threshold, max_hull_vertices, max_pieces)
    cache_dir = cache_dir or default_cache_dir()
    pieces = load_pieces(cache_dir, key, info)
    if pieces is not None:
        return pieces, True
    t0 = time.perf_counter()
    pieces = decompose_isolated(vertices, faces, threshold, max_hull_vertices, max_pieces)
    compute_s = time.perf_counter() - t0
    if info is not None:
        info["compute_s"] = compute_s
    try:
        save_pieces(cache_dir, key, pieces, compute_s)
    except OSError as e:
        log.warning("could not write the decomposition cache in %s (%s)", cache_dir, e)
    return pieces, False


def decompose_part(part, scene, cache_dir=None, info: dict | None = None):
    """A part's convex pieces at the scene's CoACD settings, through the cache.

    Parameters
    ----------
    part : planning.part.Part
        The metric part (its ``vertices``, m, and ``faces``).
    scene : params.SceneParams
        ``coacd_threshold``, ``max_hull_vertices`` and ``max_pieces`` are used.

    Returns (pieces, hit) as :func:`decompose_cached`.
    """
    return decompose_cached(part.vertices, part.faces, scene.coacd_threshold,
                            scene.max_hull_vertices, scene.max_pieces, cache_dir, info)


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
    found = _load_colliders(path)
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


def _load_colliders(path: str):
    """The cached Colliders at ``path``, or None (absent; unreadable: removed)."""
    if not os.path.exists(path):
        return None
    try:
        with np.load(path) as z:
            pieces = [(z[f"v{i}"].astype(np.float64), z[f"f{i}"].astype(np.int32))
                      for i in range(int(z["n"]))]
            report = json.loads(z["report"].tobytes().decode())
        return colliders.colliders_from_dict(report, pieces)
    except Exception as e:  # truncated by a kill, or an old format
        log.warning("dropping unreadable cache entry %s (%s)", path, e)
        os.unlink(path)
        return None
