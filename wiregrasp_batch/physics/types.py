"""What the simulation backends (Warp and MuJoCo C) take and give, their fields taken from the
per-world state table (``state.FIELDS``). Pure data.

:class:`Lift`: what a backend lifts grasps in (the scene, the hooks' motion, the rules).
:class:`LiveState`: the undecided worlds of a batch handed from one backend to another
mid-lift: ``worlds``, the MuJoCo state of :data:`DATA_FIELDS` and every exported field of the
table. :class:`BatchResult`: the per-grasp outcome of a batch: the table's result arrays
(:data:`RESULT_FIELDS`), ``untrusted``, and the batch's counts, timings and notes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.physics import state
from wiregrasp_batch.physics.drive import LiftMotion
from wiregrasp_batch.physics.verdicts import VerdictRules


@dataclass(frozen=True)
class Lift:
    """What every backend lifts grasps in: the scene and the lift that judges them.

    Attributes
    ----------
    mjm : mujoco.MjModel
        The scene (``scene.build_scene``).
    info : scene.SceneInfo
        Its addresses and sizes.
    motion : drive.LiftMotion
        The hooks' motion.
    rules : verdicts.VerdictRules
        The verdicts' thresholds.
    """

    mjm: object
    info: object
    motion: LiftMotion
    rules: VerdictRules

    @classmethod
    def of(cls, config, mjm, info) -> Lift:
        """The lift of a run (``params.Config``) in a scene."""
        return cls(mjm=mjm, info=info, motion=LiftMotion.of(config.sim),
                   rules=VerdictRules.of(config, info))

    @property
    def timestep_s(self) -> float:
        """The model's timestep, s."""
        return float(self.mjm.opt.timestep)

DATA_FIELDS = (
    ("time", "(k,) float64", "Each world's time, s (``step * timestep`` up to the backend's "
                             "rounding: MuJoCo C and Warp add the timestep step by step)."),
    ("qpos", "(k, nq) float64", "Positions."),
    ("qvel", "(k, nv) float64", "Velocities."),
    ("qacc_warmstart", "(k, nv) float64", "The solver's warm start for the next step."),
    ("cvel", "(k, nbody, 6) float64", "The bodies' com-based velocities (angular, linear) "
                                      "after the last step: mujoco_warp's weld rows read them "
                                      "at the next step, before it computes them anew."),
)
"""The MuJoCo state a hand-over carries besides the verdict state: name, shape, meaning."""

RESULT_FIELDS = tuple(name for f in state.FIELDS for name in f.result) + ("untrusted",)
"""The per-grasp arrays of a BatchResult (those a rerun or a hand-over writes back)."""


def _shape(f: state.Field, n: str = "k") -> str:
    return f"({', '.join([n, *map(str, f.shape)])}{',' if not f.shape else ''})"


def _attributes(entries) -> str:
    return "\n".join(f"    {name} : {shape}\n        {doc}" for name, shape, doc in entries)


def _take(self, rows):
    """The state of some of these worlds (rows: indices into this state)."""
    rows = np.asarray(rows)
    return type(self)(**{f.name: np.asarray(getattr(self, f.name))[rows]
                         for f in dataclasses.fields(self)})


def _untrusted(self) -> np.ndarray:
    """(k,) bool: already untrusted on the first backend (an overflow bit set)."""
    return np.asarray(self.overflow) != 0


_LIVE = [("worlds", "(k,) int", "Their indices in the batch (the grasps they run).")]
_LIVE += list(DATA_FIELDS)
_LIVE += [(f.name, _shape(f) + " " + ("int64" if f.kind == "int" else "float64"), f.doc)
          for f in state.EXPORTED]

LiveState = dataclasses.make_dataclass(
    "LiveState", [(name, np.ndarray) for name, _, _ in _LIVE],
    namespace={"__module__": __name__, "take": _take, "untrusted": property(_untrusted),
               "__doc__": "The undecided worlds of a batch handed from one backend to another "
                          "mid-lift.\n\n    Attributes\n    ----------\n" + _attributes(_LIVE)})


def _result_entries():
    out = []
    for f in state.FIELDS:
        for i, name in enumerate(f.result):
            part = f" (component {i})" if len(f.result) > 1 else ""
            dtype = "int32" if f.kind == "int" else "float64"
            out.append((name, f"(n,) {dtype}", f.doc + part))
    out.append(("untrusted", "(n,) bool", "Worlds whose simulation could not be trusted "
                                          "(overflow, deep penetration): unstable."))
    out.append(("counts", "dict", "Verdict name -> count, reduced on the device."))
    out.append(("timings_s", "dict", "Seconds per phase of the backend."))
    out.append(("notes", "list of str", "What a user should know (overflows, ...)."))
    return out


BatchResult = dataclasses.make_dataclass(
    "BatchResult",
    [(name, np.ndarray) for name in RESULT_FIELDS] + [
        ("counts", dict), ("timings_s", dict, dataclasses.field(default_factory=dict)),
        ("notes", list, dataclasses.field(default_factory=list))],
    namespace={"__module__": __name__,
               "__doc__": "Per-grasp outcome of one batch (any backend).\n\n    Attributes\n"
                          "    ----------\n" + _attributes(_result_entries())})


def live_state(worlds, time, qpos, qvel, qacc_warmstart, cvel, values: dict) -> LiveState:
    """A LiveState of k worlds: their indices, MuJoCo state and ``values`` (name -> (k, ...)
    array of at least every exported field)."""
    return LiveState(worlds=worlds, time=time, qpos=qpos, qvel=qvel,
                     qacc_warmstart=qacc_warmstart, cvel=cvel,
                     **{f.name: values[f.name] for f in state.EXPORTED})


def result_arrays(values: dict, untrusted) -> dict:
    """The per-grasp arrays of a BatchResult (:data:`RESULT_FIELDS` -> array) from ``values``
    (name -> (n, ...) array of every field with a result, final verdicts already applied):
    codes int32, the rest float64, a vector split into its components."""
    out = {}
    for f in (f for f in state.FIELDS if f.result):
        a = np.asarray(values[f.name], np.int32 if f.kind == "int" else np.float64)
        for i, name in enumerate(f.result):
            out[name] = a[:, i] if len(f.result) > 1 else a
    out["untrusted"] = np.asarray(untrusted, bool)
    return out
