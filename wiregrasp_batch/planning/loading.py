"""Reading STL files: the only planning module that touches the filesystem.

Validates the file before trimesh sees it, so every kind of broken input becomes one
:class:`~wiregrasp_batch.errors.InputError` that names the file and the problem.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.errors import InputError

log = logging.getLogger(__name__)

MAX_TRIANGLES = 20_000_000
"""More triangles than any printable part needs (1 GB of binary STL): refused as absurd."""

_BINARY_DTYPE = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
_FLOAT = rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf(?:inity)?)"
_VERTEX_RE = re.compile(rb"vertex\s+(" + _FLOAT + rb")\s+(" + _FLOAT + rb")\s+(" + _FLOAT + rb")",
                        re.IGNORECASE)


@dataclass(frozen=True)
class RawMesh:
    """Triangles exactly as stored in the file.

    Attributes
    ----------
    path : str
        The file read.
    sha256 : str
        Hex digest of the file's bytes.
    triangles : (n, 3, 3) float64
        Vertex coordinates of every triangle, in the file's own units.
    encoding : str
        'binary' or 'ascii'.
    """

    path: str
    sha256: str
    triangles: np.ndarray
    encoding: str


def read_stl(path) -> RawMesh:
    """Read and validate an STL file (binary or ASCII).

    Raises
    ------
    InputError
        Missing file, folder, empty file, not an STL, truncated binary STL, absurd triangle
        count, NaN/Inf coordinates, no triangles, or only degenerate triangles.
    """
    path = str(path)
    if not os.path.exists(path):
        raise InputError(path, "no such file")
    if os.path.isdir(path):
        raise InputError(path, "is a folder, not an STL file")
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise InputError(path, f"cannot read file ({e.strerror})") from None
    if not data:
        raise InputError(path, "file is empty")
    sha = hashlib.sha256(data).hexdigest()
    tris, enc = _parse(path, data)
    if len(tris) == 0:
        raise InputError(path, "STL holds no triangles")
    if not np.all(np.isfinite(tris)):
        bad = int(np.count_nonzero(~np.isfinite(tris).all(axis=(1, 2))))
        raise InputError(path, f"{bad} of {len(tris)} triangles have NaN or infinite coordinates")
    area2 = np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    scale = float(np.ptp(tris.reshape(-1, 3), axis=0).max())
    if scale <= 0 or not np.any(area2 > 1e-12 * scale * scale):
        raise InputError(path, f"all {len(tris)} triangles are degenerate (zero area)")
    return RawMesh(path=path, sha256=sha, triangles=tris, encoding=enc)


def _parse(path, data: bytes):
    n_bin = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if n_bin >= 0 and len(data) == 84 + 50 * n_bin:
        if n_bin > MAX_TRIANGLES:
            raise InputError(path, f"absurd triangle count {n_bin} (limit {MAX_TRIANGLES})")
        rec = np.frombuffer(data, dtype=_BINARY_DTYPE, count=n_bin, offset=84)
        return rec["v"].astype(np.float64), "binary"
    head = data[:1024].lstrip().lower()
    if head.startswith(b"solid") and b"facet" in data[:4096].lower():
        return _parse_ascii(path, data), "ascii"
    if n_bin <= 0 or not _looks_binary(data):
        raise InputError(path, "not an STL file (neither a binary STL nor ASCII 'solid ... facet')")
    if n_bin > MAX_TRIANGLES:
        raise InputError(path, f"absurd triangle count {n_bin} in the binary header "
                               f"(limit {MAX_TRIANGLES})")
    if len(data) < 84 + 50 * n_bin:
        raise InputError(path, f"truncated binary STL: header says {n_bin} triangles "
                               f"({84 + 50 * n_bin} bytes), file has {len(data)} bytes")
    # Longer than the header says: some exporters pad; read the triangles the header counts.
    log.warning("binary STL has %d bytes after its %d triangles; ignored",
                len(data) - 84 - 50 * n_bin, n_bin)
    rec = np.frombuffer(data, dtype=_BINARY_DTYPE, count=n_bin, offset=84)
    return rec["v"].astype(np.float64), "binary"


def _looks_binary(data: bytes) -> bool:
    """A truncated file that was a binary STL: whole records decode to finite floats."""
    n = (len(data) - 84) // 50
    if n <= 0:
        return False
    rec = np.frombuffer(data, dtype=_BINARY_DTYPE, count=min(n, 1000), offset=84)
    with np.errstate(all="ignore"):
        v = rec["v"].astype(np.float64)
        return bool(np.all(np.isfinite(v)) and np.abs(v).max() < 1e9)


def _parse_ascii(path, data: bytes) -> np.ndarray:
    vals = _VERTEX_RE.findall(data)
    if len(vals) > 3 * MAX_TRIANGLES:
        raise InputError(path, f"absurd triangle count {len(vals) // 3} (limit {MAX_TRIANGLES})")
    n_facets = len(re.findall(rb"\bendfacet\b", data, re.IGNORECASE))
    if len(vals) % 3 or len(vals) != 3 * n_facets:
        raise InputError(path, f"malformed ASCII STL: {len(vals)} vertices for {n_facets} facets")
    try:
        v = np.array(vals, dtype=np.float64)
    except ValueError:
        raise InputError(path, "malformed ASCII STL: unreadable vertex coordinates") from None
    return v.reshape(-1, 3, 3)
