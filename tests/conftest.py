import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

PARTS_DIR = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "parts")
EXAMPLES_DIR = os.path.join(os.path.dirname(__file__), "..", "examples")
SCENE_PARTS_DIR = os.path.join(os.path.dirname(__file__), "..", "scenes", "parts")


@pytest.fixture(autouse=True, scope="session")
def _decomposition_cache(tmp_path_factory):
    """Decompositions go to a cache of the test session's own (never the user's), shared by
    its tests."""
    old = os.environ.get("WIREGRASP_CACHE_DIR")
    os.environ["WIREGRASP_CACHE_DIR"] = str(tmp_path_factory.mktemp("wgcache"))
    yield
    if old is None:
        os.environ.pop("WIREGRASP_CACHE_DIR", None)
    else:
        os.environ["WIREGRASP_CACHE_DIR"] = old


def pytest_addoption(parser):
    parser.addoption("--cpu", action="store_true", default=True,
                     help="run Warp code on its CPU device (the default; CI has no GPU)")


@pytest.fixture
def real_parts():
    """Paths of the real STL parts: ../shared/parts when beside this checkout, else the copies
    in scenes/parts and examples/ (all of them but the broken-mesh one)."""
    if os.path.isdir(PARTS_DIR):
        dirs = [PARTS_DIR]
    else:
        dirs = [SCENE_PARTS_DIR, EXAMPLES_DIR]
    return sorted(os.path.join(d, f) for d in dirs for f in os.listdir(d)
                  if f.lower().endswith(".stl"))
