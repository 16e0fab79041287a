"""The memory a part's planning takes, estimated before the work from its triangles and shells,
and the cap on it (``--max-triangles``). Pure.

Planning holds the file's triangles several times over (float64 coordinates, the merged mesh,
trimesh's caches, the outline's bitmaps) and splitting a file into bodies holds a record per
shell. Measured on spheres of 0.33 and 1.3 million triangles and on files of 3,000 to 20,000
separate triangles (``plan``, peak resident memory, Python 3.11, 2-core machine): about 0.85 kB
a triangle and 2.5 kB a shell over 0.2-0.3 GB of modules; the estimate rounds them up. A part
over the cap is refused in one line, before the work, with the estimate: a 5-million-triangle
file in the time it takes to read its header.
"""

from __future__ import annotations

from wiregrasp_batch.errors import InputError

BASE_BYTES = 300e6
"""The modules and the planning's fixed buffers, bytes."""

TRIANGLE_BYTES = 1000.0
"""Memory per triangle while planning, bytes."""

SHELL_BYTES = 4000.0
"""Memory per shell while splitting a file into bodies, bytes."""


def planning_bytes(n_triangles: int, n_shells: int = 1) -> float:
    """Estimated peak memory of planning a file of ``n_triangles`` in ``n_shells`` shells,
    bytes: :data:`BASE_BYTES` and what grows with the mesh (:func:`mesh_bytes`)."""
    return BASE_BYTES + mesh_bytes(n_triangles, n_shells)


def mesh_bytes(n_triangles: int, n_shells: int = 1) -> float:
    """The part of :func:`planning_bytes` that grows with the mesh, bytes."""
    return TRIANGLE_BYTES * n_triangles + SHELL_BYTES * max(n_shells, 1)


def _size(n: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def check_budget(path: str, n_triangles: int, n_shells: int | None,
                 max_triangles: int) -> None:
    """Refuse a file whose mesh would take more planning memory than ``max_triangles``
    triangles of one shell do (``--max-triangles``). ``n_shells`` None: not counted yet
    (one).

    Raises
    ------
    InputError
        The estimate, what it is made of, and the cap, in one line.
    """
    shells = 1 if n_shells is None else n_shells
    need, cap = mesh_bytes(n_triangles, shells), mesh_bytes(max_triangles)
    if need <= cap:
        return
    what = f"{n_triangles} triangles" + ("" if n_shells is None else
                                         f" in {n_shells} shell{'s' if n_shells > 1 else ''}")
    raise InputError(path, f"{what}: planning would take about "
                           f"{_size(planning_bytes(n_triangles, shells))} of memory, "
                           f"{_size(need)} of it for the mesh ({TRIANGLE_BYTES / 1e3:g} kB a "
                           f"triangle, {SHELL_BYTES / 1e3:g} kB a shell), more than the "
                           f"{_size(cap)} of --max-triangles {max_triangles}; raise it where "
                           f"the memory is there, or simplify the mesh")
