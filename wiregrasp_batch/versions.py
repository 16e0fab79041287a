"""The versions a result was made with: this tool, its physics packages, the output layout.

Read from the installed packages' metadata, so that ``--version`` and every result file can
name them without importing MuJoCo or Warp.
"""

from __future__ import annotations

import platform
from importlib import metadata

from wiregrasp_batch import __version__

SCHEMA_VERSION = 2
"""Layout of plan.json, results.json and best_grasp.json (``docs/schema/``): raised when a key
changes its meaning or disappears; new keys keep it."""

# Distribution names of the packages a result depends on, by the key results.json uses.
_PACKAGES = (("mujoco", "mujoco"), ("mujoco_warp", "mujoco-warp"), ("warp", "warp-lang"),
             ("numpy", "numpy"), ("trimesh", "trimesh"), ("coacd", "coacd"))


def tool_version() -> str:
    """This package's version (``wiregrasp_batch.__version__``)."""
    return __version__


def package_version(dist: str) -> str | None:
    """The installed version of distribution ``dist``, or None where it is not installed."""
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict:
    """``{"wiregrasp_batch": ..., "mujoco": ..., "mujoco_warp": ..., "warp": ..., "numpy": ...,
    "trimesh": ..., "coacd": ..., "python": ...}`` (None for a package not installed)."""
    out = {"wiregrasp_batch": tool_version()}
    out.update({key: package_version(dist) for key, dist in _PACKAGES})
    out["python"] = platform.python_version()
    return out


def version_line() -> str:
    """``--version``'s line: the tool and the physics packages it runs on."""
    v = versions()
    return (f"wiregrasp_batch {v['wiregrasp_batch']} (mujoco {v['mujoco']}, mujoco_warp "
            f"{v['mujoco_warp']}, warp {v['warp']}, Python {v['python']})")
