import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

PARTS_DIR = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "parts")
EXAMPLES_DIR = os.path.join(os.path.dirname(__file__), "..", "examples")


def pytest_addoption(parser):
    parser.addoption("--cpu", action="store_true", default=True,
                     help="run Warp code on its CPU device (the default; CI has no GPU)")


@pytest.fixture
def parts_dir():
    if not os.path.isdir(PARTS_DIR):
        pytest.skip("../shared/parts is not beside this checkout")
    return PARTS_DIR
