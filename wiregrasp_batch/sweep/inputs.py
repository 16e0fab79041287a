"""A sweep's inputs: the STL files under folders or matching globs, found without following
links out of them (a link loop cannot make the walk endless)."""

from __future__ import annotations

import fnmatch
import glob
import os

from wiregrasp_batch.files import inside


def find_stl_files(inputs) -> list:
    """STL files under folders (recursively) or matching globs; case-insensitive extension.

    Folders are walked and ``**`` is matched without following links to folders, so a link
    loop cannot make the walk endless and no link leads the walk out of an input folder. A
    link to a file outside the folder it was found in is returned with that problem; a
    dangling link is returned as a file (reading it then says so).

    Returns
    -------
    list of (str, str or None)
        Sorted absolute paths, each with the problem that keeps it from being read (None for
        none).

    Raises
    ------
    FileNotFoundError
        An input that matches nothing (a glob) or does not exist.
    """
    found = {}
    for item in inputs:
        for path, root in _expand(item):
            if os.path.isdir(path) and (root is None or not os.path.islink(path)):
                found.update(_walk(path))
            elif root is None or not os.path.isdir(path):
                found[os.path.abspath(path)] = None if root is None else _outside(path, root)
    return sorted(found.items())


def _expand(item: str) -> list:
    """(path, root) pairs of one input: itself (root None), or a glob's matches with the
    folder the glob starts from."""
    if not glob.has_magic(item):
        if not os.path.lexists(item):
            raise FileNotFoundError(item)
        return [(item, None)]
    root, pattern = _split_glob(item)
    matches = [(m, root) for m in _glob_without_links(root, pattern)]
    if not matches:
        raise FileNotFoundError(item)
    return matches


def _split_glob(item: str):
    """(root folder, pattern components): the leading components without magic, the rest."""
    parts = item.split(os.sep)
    k = next(i for i, p in enumerate(parts) if glob.has_magic(p))
    root = os.sep.join(parts[:k]) or (os.sep if item.startswith(os.sep) else os.curdir)
    return root, [p for p in parts[k:] if p]


def _glob_without_links(root: str, pattern: list) -> list:
    """Paths under ``root`` matching ``pattern`` (components; ``**``: any number of folders),
    found without entering linked folders; hidden names match only patterns that say so."""
    depth = None if "**" in pattern else len(pattern)
    out = []
    for dirpath, dirs, files in os.walk(root):
        rel = os.path.relpath(dirpath, root)
        prefix = [] if rel == os.curdir else rel.split(os.sep)
        for name in dirs + files:
            if _matches(prefix + [name], pattern):
                out.append(os.path.join(dirpath, name))
        if depth is not None and len(prefix) + 1 >= depth:
            dirs.clear()  # deeper folders cannot match
    return out


def _matches(parts: list, pattern: list) -> bool:
    if not pattern:
        return not parts
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_matches(parts[i:], rest) for i in range(len(parts) + 1)
                   if not any(p.startswith(".") for p in parts[:i]))
    return (bool(parts) and (head.startswith(".") or not parts[0].startswith("."))
            and fnmatch.fnmatchcase(parts[0], head) and _matches(parts[1:], rest))


def _walk(folder: str) -> dict:
    """Every ``*.stl`` under ``folder`` (any case; links to folders not followed)."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            if f.lower().endswith(".stl"):
                p = os.path.join(root, f)
                out[os.path.abspath(p)] = _outside(p, folder)
    return out


def _outside(path: str, folder: str):
    """The problem of a link that leads out of ``folder``, or None."""
    if not os.path.islink(path) or not os.path.exists(path):
        return None  # a plain file, or a dangling link / loop that reading reports
    if inside(path, folder):
        return None
    return (f"symbolic link to {os.path.realpath(path)}, outside the input folder {folder}: "
            f"not followed")
