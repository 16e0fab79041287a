"""Convex decomposition of the part with CoACD, for collision. Pure (no files).

Every piece is returned as its own convex hull with at most ``max_hull_vertices`` vertices, which
is what MuJoCo collides anyway; capping them keeps the GJK/EPA narrow phase cheap on the GPU.
CoACD, trimesh and scipy are imported where they are used: the command line imports this module,
and its ``--help`` should not wait for them.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import re
import subprocess
import sys
import threading

import numpy as np

from wiregrasp_batch.children import child_env, die_with_parent_from_env

log = logging.getLogger(__name__)


def mesh_key(vertices, faces, threshold: float, max_hull_vertices: int, max_pieces: int = 32,
             seed: int = 0) -> str:
    """Cache key: sha256 of the metric mesh and the decomposition parameters."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    h.update(f"coacd|{threshold:.6g}|{max_hull_vertices}|{max_pieces}|{seed}".encode())
    return h.hexdigest()


def convex_decomposition(vertices, faces, threshold: float = 0.05, max_hull_vertices: int = 64,
                         max_pieces: int = 32, seed: int = 0, preprocess: str = "auto",
                         log_level: str = "error"):
    """Decompose a mesh into convex pieces.

    Parameters
    ----------
    vertices : (n, 3) float
        Mesh vertices, m.
    faces : (m, 3) int
        Triangles.
    threshold : float
        CoACD concavity threshold.
    max_hull_vertices : int
        Cap on the vertices of each piece's hull.
    max_pieces : int
        Cap on the number of pieces (CoACD's max_convex_hull, merging beyond it).
    log_level : str
        CoACD's ('info': it tells each round of its search on stdout, :func:`search_progress`
        reads them).

    Returns
    -------
    list of (verts (k, 3) float64, faces (j, 3) int32)
        Convex pieces in the part frame, m.
    """
    import trimesh

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if is_small_and_convex(v, f):  # already convex (a box): one piece, no search
        parts = [(v, f)]
    else:
        import coacd

        coacd.set_log_level(log_level)
        parts = coacd.run_coacd(coacd.Mesh(v, f), threshold=threshold, decimate=True,
                                max_ch_vertex=max_hull_vertices, max_convex_hull=max_pieces,
                                seed=seed, preprocess_mode=preprocess)
    pieces = []
    for pv, pf in parts:
        hull = trimesh.Trimesh(np.asarray(pv, dtype=np.float64), np.asarray(pf)).convex_hull
        hull = cap_hull_vertices(hull, max_hull_vertices)
        if hull.volume <= 0:
            continue
        pieces.append((np.asarray(hull.vertices, np.float64), np.asarray(hull.faces, np.int32)))
    if not pieces:
        raise ValueError("CoACD returned no convex piece with volume")
    return pieces


def merge_coplanar(vertices, faces, tolerance_m: float):
    """A convex piece's hull with faces coplanar to within ``tolerance_m`` merged (qhull's
    pre-merge ``C-n``), keeping only the merged hull's vertices: a subset of the piece's own,
    every dropped one within about ``tolerance_m`` of the new hull.

    CoACD's hulls carry vertices a few micrometres off the faces and edges they lie on. MuJoCo
    C's plane-mesh collision takes the deepest vertex and those of its hull neighbours within
    reach of the plane; on such a face the deepest vertex of a part resting on it switches
    between near-equal ones, the contacts move or drop out, and the part rocks on the bed (kicks
    of 0.19 rad/s every few tenths of a second, docs/performance.md). Merged, a face's corners
    are its only vertices. A piece qhull cannot hull (flat, degenerate) is returned as it is.

    Parameters
    ----------
    vertices : (k, 3) float
        The piece's vertices, m.
    faces : (j, 3) int
    tolerance_m : float
        Merge distance, m; 0 returns the piece unchanged.

    Returns
    -------
    (verts (k', 3) float64, faces (j', 3) int32), k' <= k
    """
    v = np.asarray(vertices, np.float64)
    if tolerance_m <= 0:
        return v, np.asarray(faces, np.int32)
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(v, qhull_options=f"Qt C-{tolerance_m:.9g}")
    except (QhullError, ValueError):
        return v, np.asarray(faces, np.int32)
    keep = np.unique(hull.simplices)
    index = np.full(len(v), -1, np.int64)
    index[keep] = np.arange(len(keep))
    return v[keep], index[hull.simplices].astype(np.int32)


def farthest_points(points, k: int) -> np.ndarray:
    """At most ``k`` of ``points`` (n, 3), chosen farthest first from the one farthest from
    their mean."""
    v = np.asarray(points, np.float64)
    if len(v) <= k:
        return v
    chosen = [int(np.argmax(np.linalg.norm(v - v.mean(axis=0), axis=1)))]
    d = np.linalg.norm(v - v[chosen[0]], axis=1)
    while len(chosen) < k:
        j = int(np.argmax(d))
        chosen.append(j)
        d = np.minimum(d, np.linalg.norm(v - v[j], axis=1))
    return v[chosen]


def cap_hull_vertices(hull, max_vertices: int):
    """Hull of at most ``max_vertices`` of its vertices (:func:`farthest_points`)."""
    if len(hull.vertices) <= max_vertices:
        return hull
    import trimesh

    return trimesh.Trimesh(farthest_points(hull.vertices, max_vertices)).convex_hull


def is_small_and_convex(v, f) -> bool:
    """Whether the mesh has at most 64 vertices and is its own convex hull (a box): its one
    piece is itself, CoACD has nothing to do."""
    import trimesh

    if len(v) > 64:
        return False
    m = trimesh.Trimesh(v, f, process=True)
    return bool(m.is_volume and abs(m.convex_hull.volume - m.volume) <= 1e-9 * m.convex_hull.volume)


class DecompositionError(RuntimeError):
    """CoACD failed on this mesh (it can abort the whole process, hence the subprocess)."""


# CoACD asserts (and aborts the process) on some meshes; each attempt runs in a child process.
# The second attempt forces its manifold preprocessing and another seed.
_ATTEMPTS = (("auto", 0), ("on", 1))


_ROUND = re.compile(r"\[CoACD\] \[info\] iter (\d+) ---- waiting pool: (\d+)")
_SHARE = re.compile(r"\[CoACD\] \[info\] Processing \[([0-9.]+)%\]")
_INFO = "[CoACD] [info]"


def search_progress(line: str, state: dict) -> str | None:
    """What one line of CoACD's info log says of its search, for a person, or None: each
    round splits the pieces still too concave (``iter K ---- waiting pool: N``), and within
    it reports the share of them started (``Processing [P%]``, from parallel threads: out of
    order, the largest counts). ``state`` keeps the round."""
    m = _ROUND.search(line)
    if m:
        state["round"], state["pool"], state["share"] = int(m[1]) + 1, int(m[2]), 0.0
        return f"round {state['round']}: splitting {state['pool']} pieces"
    m = _SHARE.search(line)
    if m and "round" in state:
        state["share"] = max(state["share"], float(m[1]))
        return (f"round {state['round']}: splitting {state['pool']} pieces, "
                f"{state['share']:.0f} % started")
    return None


def _run_child(cmd, mesh: bytes, timeout_s: float, on_progress):
    """Run the child ``cmd`` with ``mesh`` on its stdin; returns (exit status, stdout bytes,
    its stderr's lines other than CoACD's info log), or None when it ran past ``timeout_s``.
    Each info line it writes is told to ``on_progress`` (:func:`search_progress`) as it
    comes."""
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=child_env())
    other, state = [], {}

    def read_stderr():
        for raw in proc.stderr:
            line = raw.decode(errors="replace").rstrip("\n")
            if _INFO not in line:
                other.append(line)
                continue
            said = search_progress(line, state)
            if said is not None and on_progress is not None:
                on_progress(said)

    expired = threading.Event()

    def kill():
        expired.set()
        proc.kill()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    timer = threading.Timer(timeout_s, kill)
    timer.start()
    try:
        try:
            proc.stdin.write(mesh)  # the child reads all of it before it writes anything
            proc.stdin.close()
        except BrokenPipeError:  # it died first: its exit status and stderr say why
            pass
        out = proc.stdout.read()
        code = proc.wait()
        reader.join()
    finally:
        timer.cancel()
        if proc.poll() is None:  # interrupted here (Ctrl-C): the child goes too
            proc.kill()
            proc.wait()
    return None if expired.is_set() else (code, out, other)


def decompose_isolated(vertices, faces, threshold, max_hull_vertices, max_pieces,
                       timeout_s: float = 1800.0, on_progress=None):
    """:func:`convex_decomposition` in a child process, so a CoACD abort cannot kill the caller.

    A mesh that is convex already needs no CoACD, and no child. The mesh goes to the child on
    its stdin and the pieces come back on its stdout (NumPy ``.npz`` bytes): no temporary
    file, so a process killed at any moment leaves nothing behind. ``on_progress``, if given,
    is told each step of CoACD's search in words (:func:`search_progress`).

    Raises
    ------
    DecompositionError
        Every attempt failed (the message says how).
    """
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    if is_small_and_convex(v, f):  # no CoACD to run, hence no process to isolate it in
        return convex_decomposition(v, f, threshold, max_hull_vertices, max_pieces)
    errors = []
    mesh = _npz_bytes(v=v, f=f)
    for preprocess, seed in _ATTEMPTS:
        cmd = [sys.executable, "-m", "wiregrasp_batch.physics.decompose", repr(threshold),
               str(max_hull_vertices), str(max_pieces), str(seed), preprocess,
               "info" if on_progress is not None else "error"]
        r = _run_child(cmd, mesh, timeout_s, on_progress)
        if r is None:
            errors.append(f"timed out after {timeout_s:.0f} s")
            continue
        code, out, stderr = r
        if code == 0 and out:
            return pieces_from_npz(out)
        tail = ([ln for ln in stderr if ln.strip()] or [f"exit status {code}"])[-1]
        errors.append(tail[-160:])
        log.info("CoACD attempt (preprocess=%s, seed=%d) failed: %s", preprocess, seed, tail)
    raise DecompositionError("CoACD convex decomposition failed: " + "; ".join(errors))


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def pieces_to_npz(pieces, **extra) -> bytes:
    """Convex pieces ``[(vertices (n, 3), faces (m, 3)), ...]`` as ``.npz`` bytes: ``n`` and
    ``v{i}``, ``f{i}`` per piece, with the scalars of ``extra`` beside them (the child's reply
    and the cache's entry are this one format)."""
    arrays = {"n": np.array(len(pieces))}
    arrays.update({k: np.array(x) for k, x in extra.items()})
    for i, (v, f) in enumerate(pieces):
        arrays[f"v{i}"], arrays[f"f{i}"] = v, f
    return _npz_bytes(**arrays)


def pieces_from_npz(data, extra: dict | None = None) -> list:
    """The pieces of :func:`pieces_to_npz`'s bytes (or a path to them): vertices float64, faces
    int32. ``extra``, if given, receives its other scalars (float)."""
    with np.load(io.BytesIO(data) if isinstance(data, bytes) else data) as z:
        pieces = [(z[f"v{i}"].astype(np.float64), z[f"f{i}"].astype(np.int32))
                  for i in range(int(z["n"]))]
        if extra is not None:
            extra.update({k: float(z[k]) for k in z.files
                          if k != "n" and not (k[0] in "vf" and k[1:].isdigit())})
    return pieces


def _main(argv):
    """The child: the mesh (.npz) on stdin, the pieces (.npz) on stdout; anything CoACD
    prints goes to stderr."""
    die_with_parent_from_env()  # a killed caller takes its CoACD run down with it
    result = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # C++ code printing to stdout cannot spoil the result
    threshold, max_v, max_p, seed, preprocess, log_level = argv
    with np.load(io.BytesIO(sys.stdin.buffer.read())) as z:
        v, f = z["v"], z["f"]
    pieces = convex_decomposition(v, f, float(threshold), int(max_v), int(max_p), int(seed),
                                  preprocess, log_level)
    result.write(pieces_to_npz(pieces))
    result.close()


if __name__ == "__main__":
    _main(sys.argv[1:])
