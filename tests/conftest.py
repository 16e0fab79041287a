import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

PARTS_DIR = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "parts")
EXAMPLES_DIR = os.path.join(os.path.dirname(__file__), "..", "examples")
SCENE_PARTS_DIR = os.path.join(os.path.dirname(__file__), "..", "scenes", "parts")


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
