import hashlib
import os
import shutil
import sys

import pytest

# Before anything imports mujoco, which picks its OpenGL backend then (the package sets the
# same default on import): offscreen EGL for the lift videos.
os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(__file__))

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
# The real parts inside this repository: the benchmark's (shipped as package data) and the
# example, which is the benchmark's angle_block again (counted once).
REAL_PART_DIRS = (os.path.join(ROOT, "scenes", "parts"),
                  os.path.join(ROOT, "examples"))


# CoACD's decompositions of the real parts the tests lift (tests/data/coacd/<key>.npz, as the
# cache stores them): a cold one of angle_block takes a minute on two cores, and what the
# tests check there is the lift, not CoACD. A key that no longer matches is simply computed.
SEEDED_PIECES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "coacd")


@pytest.fixture(autouse=True, scope="session")
def _decomposition_cache(tmp_path_factory):
    """Decompositions go to a cache of the test session's own (never the user's), shared by
    its tests, holding the real parts' decompositions from the start."""
    old = os.environ.get("WIREGRASP_CACHE_DIR")
    cache = tmp_path_factory.mktemp("wgcache")
    shutil.copytree(SEEDED_PIECES, cache / "coacd")
    os.environ["WIREGRASP_CACHE_DIR"] = str(cache)
    yield
    if old is None:
        os.environ.pop("WIREGRASP_CACHE_DIR", None)
    else:
        os.environ["WIREGRASP_CACHE_DIR"] = old


@pytest.fixture
def real_parts():
    """Paths of the distinct real STL parts in scenes/parts and examples/ (a
    file whose bytes an earlier one has is left out), sorted by folder and name."""
    paths, seen = [], set()
    for d in REAL_PART_DIRS:
        for name in sorted(os.listdir(d)):
            path = os.path.join(d, name)
            if not name.lower().endswith(".stl"):
                continue
            with open(path, "rb") as f:
                digest = hashlib.sha256(f.read()).hexdigest()
            if digest not in seen:
                seen.add(digest)
                paths.append(path)
    return paths
