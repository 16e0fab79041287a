"""The heavy optional modules, each imported on its first use: ``lazy.warp``, ``lazy.ray``,
``lazy.warp_batch`` (``physics.warp_batch``, which imports warp and mujoco_warp).

Every other import of the package stands at the top of its module. These would cost every
command seconds (Warp loads its runtime and looks for CUDA; Ray is an optional extra, not
installed by default) while only ``bench`` (Warp's device, array sizes and pools) and ``sweep
--ray`` use them, so a module names them here and they load when first touched (PEP 562): a
command that never touches one never loads it, and a missing one fails where it is needed, with
its own ImportError. The physics modules import Warp, mujoco_warp and CoACD themselves, where
their kernels and decompositions run.
"""

from __future__ import annotations

import importlib

_MODULES = {"warp": "warp", "ray": "ray", "warp_batch": "wiregrasp_batch.physics.warp_batch"}


def __getattr__(name: str):
    if name not in _MODULES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(_MODULES[name])
    globals()[name] = module
    return module


def __dir__():
    return sorted(set(globals()) | set(_MODULES))
