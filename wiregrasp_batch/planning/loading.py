"""Reading the inputs, STL files and GRASPS.json: the only planning module that touches the
filesystem.

Validates a file before trimesh sees it, so every kind of broken input becomes one
:class:`~wiregrasp_batch.errors.InputError` that names the file and the problem. Only regular
files are read, and only up to a size checked before reading (:func:`open_regular`): a FIFO
cannot block a run, nor /dev/zero fill its memory.
"""

from __future__ import annotations

import errno
import hashlib
import json
import logging
import os
import re
import stat
from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.errors import InputError
from wiregrasp_batch.params import BEDS
from wiregrasp_batch.planning.budget import check_budget

log = logging.getLogger(__name__)

MAX_TRIANGLES = 20_000_000
"""More triangles than any printable part needs (1 GB of binary STL): refused as absurd."""

MAX_FILE_BYTES = 84 + 50 * MAX_TRIANGLES
"""Largest file read, bytes: a binary STL of ``MAX_TRIANGLES``. Checked before reading."""

MAX_GRASPS = 100_000
"""Most grasps a GRASPS.json may hold (each is validated and, by default, ranked from 16
trials)."""

MAX_GRASPS_BYTES = 64 << 20
"""Largest GRASPS.json read, bytes (checked before parsing): 100000 grasps take ~35 MB."""

MAX_HOOK_M = 1000.0
"""Farthest a hook's coordinate may lie from the part frame's origin, m: no part is 100 m across
(``plan.MAX_PART_M``) nor lies a kilometre from its file's origin. Beyond, the position is
absurd (1e300 m would overflow the simulation), refused before any work."""

_NOT_REGULAR = ((stat.S_ISDIR, "is a folder, not an STL file"),
                (stat.S_ISFIFO, "is a FIFO (named pipe), not a regular file"),
                (stat.S_ISCHR, "is a character device, not a regular file"),
                (stat.S_ISBLK, "is a block device, not a regular file"),
                (stat.S_ISSOCK, "is a socket, not a regular file"))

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


def read_stl(path, max_triangles: int | None = None) -> RawMesh:
    """Read and validate an STL file (binary or ASCII).

    ``max_triangles``: the cap on planning memory (``budget.check_budget``), checked on a
    binary STL's header before the rest is read, on an ASCII one once parsed (None: only the
    absurd counts are refused).

    Raises
    ------
    InputError
        Missing file, not a regular file (folder, FIFO, device, socket), dangling link or
        link loop, over ``MAX_FILE_BYTES``, empty file, not an STL, truncated binary STL,
        absurd triangle count, over the memory cap, NaN/Inf coordinates, no triangles, or only
        degenerate triangles.
    """
    path = os.fspath(path)
    with open_regular(path) as f:
        try:
            size = os.fstat(f.fileno()).st_size
            head = f.read(84)
            n = int.from_bytes(head[80:84], "little") if len(head) == 84 else -1
            if max_triangles is not None and n > 0 and size == 84 + 50 * n:  # binary, whole
                check_budget(path, n, None, max_triangles)
            data = head + f.read(MAX_FILE_BYTES + 1 - len(head))
        except OSError as e:
            raise InputError(path, f"cannot read file ({e.strerror})") from None
    if len(data) > MAX_FILE_BYTES:
        raise InputError(path, f"file grew past {MAX_FILE_BYTES} bytes while being read")
    if not data:
        raise InputError(path, "file is empty")
    sha = hashlib.sha256(data).hexdigest()
    tris, enc = _parse(path, data)
    if max_triangles is not None:
        check_budget(path, len(tris), None, max_triangles)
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


def _open_error(path, e: OSError) -> str:
    """What went wrong opening ``path``, in words (a dangling link is not 'no such file')."""
    if e.errno == errno.ENOENT:
        if os.path.islink(path):
            return f"dangling symbolic link (its target {os.readlink(path)!r} does not exist)"
        return "no such file"
    if e.errno == errno.ELOOP:
        return "symbolic link loop"
    return f"cannot read file ({e.strerror})"


def _check_regular(path, st: os.stat_result, max_bytes: int, what: str = "STL") -> None:
    for test, message in _NOT_REGULAR:
        if test(st.st_mode):
            raise InputError(path, message if what == "STL" else
                             message.replace("an STL file", f"a {what}"))
    if not stat.S_ISREG(st.st_mode):
        raise InputError(path, "not a regular file")
    if st.st_size > max_bytes:
        raise InputError(path, f"file is {st.st_size} bytes, more than the {max_bytes} bytes "
                               f"of the largest {what} accepted")


def open_regular(path, max_bytes: int = MAX_FILE_BYTES, what: str = "STL"):
    """Open a regular file of at most ``max_bytes`` for binary reading (``what``: the kind of
    file, for the messages).

    Anything else (FIFO, device, socket, folder, dangling link, link loop) is refused before a
    byte is read, so a FIFO cannot block and /dev/zero cannot fill memory. The file is opened
    non-blocking and checked again on its descriptor, so a path swapped after the first check
    is refused too.

    Raises
    ------
    InputError
        Not a regular file, too large, or not readable.
    """
    path = os.fspath(path)
    try:
        _check_regular(path, os.stat(path), max_bytes, what)
        flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0)
        fd = os.open(path, flags)
    except OSError as e:
        raise InputError(path, _open_error(path, e)) from None
    f = os.fdopen(fd, "rb")
    try:
        _check_regular(path, os.fstat(fd), max_bytes, what)
    except BaseException:
        f.close()
        raise
    return f


def check_regular_file(path, max_bytes: int = MAX_FILE_BYTES, what: str = "STL") -> None:
    """Refuse, reading nothing, what :func:`open_regular` refuses (a missing file, a folder, a
    device, a FIFO, a file over ``max_bytes``), with its reason."""
    open_regular(path, max_bytes, what).close()


def read_regular_file(path, max_bytes: int = MAX_FILE_BYTES, what: str = "STL") -> bytes:
    """The bytes of a regular file (see :func:`open_regular`); at most ``max_bytes``, even if
    the file grows while it is read."""
    with open_regular(path, max_bytes, what) as f:
        try:
            data = f.read(max_bytes + 1)
        except OSError as e:
            raise InputError(path, f"cannot read file ({e.strerror})") from None
    if len(data) > max_bytes:
        raise InputError(path, f"file grew past {max_bytes} bytes while being read")
    return data


def file_sha256(path, max_bytes: int = MAX_FILE_BYTES) -> str:
    """Hex sha256 of a regular file's bytes, read in 1 MiB blocks (see :func:`open_regular`)."""
    h = hashlib.sha256()
    n = 0
    with open_regular(path, max_bytes) as f:
        try:
            for block in iter(lambda: f.read(1 << 20), b""):
                n += len(block)
                if n > max_bytes:
                    raise InputError(path, f"file grew past {max_bytes} bytes while being read")
                h.update(block)
        except OSError as e:
            raise InputError(path, f"cannot read file ({e.strerror})") from None
    return h.hexdigest()


def _parse(path, data: bytes):
    n_bin = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if n_bin >= 0 and len(data) == 84 + 50 * n_bin:
        if n_bin > MAX_TRIANGLES:
            raise InputError(path, f"absurd triangle count {n_bin} (limit {MAX_TRIANGLES})")
        rec = np.frombuffer(data, dtype=_BINARY_DTYPE, count=n_bin, offset=84)
        return rec["v"].astype(np.float64), "binary"
    head = data[:1024].lstrip().lower()
    if head.startswith(b"solid") and b"facet" in data[:4096].lower():
        try:
            tris = _parse_ascii(path, data)
        except InputError:
            if not _binary_like(data, n_bin):
                raise
            tris = None
        # Some exporters write 'solid ...' into a binary STL's 80-byte header: when the text
        # yields no triangle and the body reads as binary records, it is binary (and may be
        # padded or truncated, as told below).
        if tris is not None and (len(tris) or not _binary_like(data, n_bin)):
            return tris, "ascii"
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


def _binary_like(data: bytes, n_bin: int) -> bool:
    """Whether ``data`` reads as binary STL records after its header (complete or not)."""
    return n_bin > 0 and _looks_binary(data)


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


GRASP_FILE_FORMAT = "wiregrasp_batch grasps"
"""The ``format`` of a grasp file this tool writes (``best_grasp.json``, ``grasp_K.json``)."""

_ORIENTATIONS = ("as-is", "flat")
_UNITS = ("mm", "m", "in")


@dataclass(frozen=True)
class GivenGrasps:
    """The grasps of a GRASPS.json.

    Attributes
    ----------
    xy_m : (k, 4, 2) float64
        Hook positions, part frame (the bed frame's x and y), m.
    dirs : (k, 4, 2) float64
        Unit tip directions.
    ids : (k,) int64 or None
        Each grasp's number as the file gives it (None: numbered by their place in the file).
    placement : dict or None
        The placement the grasps were made for (a grasp file of this tool's): its
        ``orientation``, ``units`` and ``rotation`` at least; None for a plain list.
    part : dict or None
        The part they were made for (``file``, ``sha256``, ``units``, ``body``).
    bed : str or None
        What the part rested in when they were validated ('powder' or 'plate'; None: not
        said).
    """

    xy_m: np.ndarray
    dirs: np.ndarray
    ids: np.ndarray | None = None
    placement: dict | None = None
    part: dict | None = None
    bed: str | None = None

    @property
    def placements(self):
        """(positions, directions), as ``pipeline.prepare`` takes them."""
        return self.xy_m, self.dirs


def read_grasps(path) -> GivenGrasps:
    """GRASPS.json -> :class:`GivenGrasps`; InputError if malformed.

    Two forms are read: a plain list of grasps, each a list of four hooks ``{x_m, y_m, dir}``;
    or a grasp file of this tool's (``format`` :data:`GRASP_FILE_FORMAT`): an object whose
    ``grasps`` each hold their ``grasp`` number and ``hooks``, beside the ``placement`` they
    were made for. A grasp's number is the file's where every grasp has one of its own (in a
    plain list: the same ``grasp`` on its four hooks) and no two share it, else its place in
    the file.

    Only a regular file of at most ``MAX_GRASPS_BYTES`` is read, of at most ``MAX_GRASPS``
    grasps; coordinates must be JSON numbers (no strings, no booleans), finite. A hook may
    carry other keys, which are ignored.
    """
    data = read_regular_file(path, MAX_GRASPS_BYTES, what="grasps file")
    if data.count(b'"x_m"') > 4 * MAX_GRASPS:  # refused before parsing builds them all
        raise InputError(path, f"holds more than the {MAX_GRASPS} grasps a grasps file may "
                               f"hold; split it into several files")
    doc = _grasps_json(path, data)
    place = part = bed = None
    if isinstance(doc, dict):
        place, part = _placement(path, doc.get("placement")), doc.get("part")
        bed = doc.get("bed")
        if bed is not None and bed not in BEDS:
            raise InputError(path, f"its bed must be one of {', '.join(BEDS)}, got {bed!r}")
        entries = doc["grasps"]
        hooks = [e.get("hooks") if isinstance(e, dict) else None for e in entries]
        numbers = [e.get("grasp") if isinstance(e, dict) else None for e in entries]
    else:
        hooks = doc
        numbers = [_list_number(g) for g in doc]
    xy = np.empty((len(hooks), 4, 2))
    d = np.empty((len(hooks), 4, 2))
    for k, g in enumerate(hooks):
        if not isinstance(g, list) or len(g) != 4:
            raise InputError(path, f"grasp {k}: must be a list of four hooks")
        for h, hook in enumerate(g):
            xy[k, h], d[k, h] = _hook(path, k, h, hook)
    ids = None
    if all(_index(n) for n in numbers) and len(set(numbers)) == len(numbers):
        ids = np.asarray(numbers, np.int64)
    return GivenGrasps(xy, d, ids, place, part if isinstance(part, dict) else None, bed)


def _index(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 1 << 62


def _list_number(grasp):
    """A plain list's grasp number: the ``grasp`` its four hooks share, else None."""
    if not isinstance(grasp, list):
        return None
    numbers = {h.get("grasp") if isinstance(h, dict) else None for h in grasp}
    return numbers.pop() if len(numbers) == 1 else None


def _placement(path, place) -> dict:
    """A grasp file's ``placement``, checked: ``orientation``, ``units`` and a (3, 3)
    ``rotation`` of numbers."""
    if not isinstance(place, dict):
        raise InputError(path, "a grasp file needs its placement (orientation, units, "
                               "rotation)")
    if place.get("orientation") not in _ORIENTATIONS:
        raise InputError(path, f"placement.orientation must be one of "
                               f"{', '.join(_ORIENTATIONS)}")
    if place.get("units") not in _UNITS:
        raise InputError(path, f"placement.units must be one of {', '.join(_UNITS)}")
    rot = place.get("rotation")
    if not (isinstance(rot, list) and len(rot) == 3 and all(
            isinstance(r, list) and len(r) == 3 and all(map(_number, r)) for r in rot)):
        raise InputError(path, "placement.rotation must be a 3 x 3 list of numbers")
    return place


def _grasps_json(path, data: bytes):
    """The grasps file's document (parsed, not yet checked grasp by grasp): a non-empty list
    of grasps, or a grasp file's object with a non-empty ``grasps``."""
    try:
        doc = json.loads(data)
    except RecursionError:
        raise InputError(path, "not valid JSON (nested too deeply)") from None
    except ValueError as e:
        raise InputError(path, f"not valid JSON ({e})") from None
    if isinstance(doc, dict):
        if doc.get("format") != GRASP_FILE_FORMAT or not isinstance(doc.get("grasps"), list) \
                or not doc["grasps"]:
            raise InputError(path, f"must be a non-empty list of grasps, or a grasp file "
                                   f"(format '{GRASP_FILE_FORMAT}' with its grasps)")
        grasps = doc["grasps"]
    elif isinstance(doc, list) and doc:
        grasps = doc
    else:
        raise InputError(path, "must be a non-empty list of grasps")
    if len(grasps) > MAX_GRASPS:
        raise InputError(path, f"holds {len(grasps)} grasps, more than the {MAX_GRASPS} a "
                               f"grasps file may hold; split it into several files")
    return doc


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _hook(path, k: int, h: int, hook):
    """Hook ``h`` of grasp ``k``: its position (2,) and unit direction (2,)."""
    v = hook.get("dir") if isinstance(hook, dict) else None
    if not (isinstance(hook, dict) and _number(hook.get("x_m")) and _number(hook.get("y_m"))
            and isinstance(v, list) and len(v) == 2 and all(map(_number, v))):
        raise InputError(path, f"grasp {k} hook {h}: needs x_m, y_m and dir [dx, dy], all "
                               f"numbers")
    try:
        p = [float(hook["x_m"]), float(hook["y_m"])]
        v = [float(v[0]), float(v[1])]
    except OverflowError:  # an integer too large for a float
        p, v = [np.inf, np.inf], [0.0, 0.0]
    n = float(np.hypot(*v))
    if not (np.all(np.isfinite(p)) and np.isfinite(n) and n > 0):
        raise InputError(path, f"grasp {k} hook {h}: non-finite position or zero direction")
    far = next((c for c in p if abs(c) > MAX_HOOK_M), None)
    if far is not None:
        raise InputError(path, f"grasp {k} hook {h}: {far:g} m from the part frame's origin, "
                               f"beyond the {MAX_HOOK_M:g} m of any hook")
    return p, [v[0] / n, v[1] / n]
