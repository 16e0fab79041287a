"""The per-world state of a lift, declared once: what every backend keeps per world. Pure.

Each :data:`FIELDS` entry is one per-world quantity: its name, its kind (and so its dtype and
shape, :data:`KINDS`), the value a world starts its grasp with, whether a grasp takes it from the
start state instead (the settled world, ``settle.py``), whether a hand-over between backends
carries it (``types.LiveState``) and the per-grasp result arrays it gives
(``types.BatchResult``). Everything else is built from the table:

* the Warp pool (``warp_batch``) holds one ``(rows, nworld)`` array per kind, ``world_<kind>``,
  whose rows are the kind's fields in table order (:class:`Row`; the kernels index them by
  field name, ``world_in.floats[Row.max_slip, worldid]``), resets a world from
  :func:`start_values`, keeps a grasp's results as a copy of its world's rows, and exports a
  hand-over through :func:`unpack`;
* the host keeps the same fields as NumPy attributes (:class:`HostState`: the verdict trackers
  of MuJoCo C);
* ``types.LiveState`` and ``types.BatchResult`` take their fields from it.

So adding a per-world quantity is one line here and the code that computes it (the kernels in
``lift_kernels``, the trackers in ``verdicts`` and ``tracker``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.physics.codes import UNDECIDED, Finish

# Kind -> (shape of one world's value, host dtype). On a Warp device ints are int32 and floats
# float32 (vecN: float32 vectors); on the host int64 and float64.
KINDS = {"int": ((), np.int64), "float": ((), np.float64), "vec2": ((2,), np.float64),
         "vec3": ((3,), np.float64), "vec4": ((4,), np.float64)}


@dataclass(frozen=True)
class Field:
    """One per-world quantity.

    Attributes
    ----------
    name : str
        Its name (an attribute of ``HostState``, ``LiveState``; a row of ``world_<kind>``).
    kind : str
        A key of :data:`KINDS`.
    reset : float or tuple
        Its value when a world starts a grasp.
    from_start : bool
        A grasp started from a start state (the settled world) takes the start's value.
    exported : bool
        Carried in a hand-over (``types.LiveState``) from one backend to another.
    result : tuple of str
        Its per-grasp ``types.BatchResult`` arrays (a vector's components one each), if any.
    doc : str
        What it is, with its unit.
    """

    name: str
    kind: str
    reset: float | tuple = 0.0
    from_start: bool = False
    exported: bool = True
    result: tuple = ()
    doc: str = ""

    @property
    def shape(self) -> tuple:
        """Shape of one world's value."""
        return KINDS[self.kind][0]

    def host(self, n: int) -> np.ndarray:
        """(n, *shape) host array at the reset value."""
        shape, dtype = KINDS[self.kind]
        return np.full((n,) + shape, self.reset, dtype)


FIELDS = (
    Field("code", "int", UNDECIDED, exported=False, result=("code",),
          doc="Failure code so far (codes.UNDECIDED: none); in a result, the final verdict."),
    Field("finish", "int", int(Finish.RUNNING), exported=False,
          doc="codes.Finish: running, proven steady, or at the end of its lift."),
    Field("step", "int", 0, from_start=True, doc="Steps of its lift the world has done."),
    Field("t_fail", "float", result=("t_fail_s",),
          doc="Time of the failure, s; in a result, of the final verdict's failure."),
    Field("t_decided", "float", exported=False, result=("t_decided_s",),
          doc="Time of the early success decision, s; in a result, when the verdict was "
              "decided: the failure, the early success, or the end of the lift."),
    Field("max_tilt", "float", result=("max_tilt_rad",),
          doc="Largest rotation from the settled orientation up to the decision, rad."),
    Field("max_slip", "float", result=("max_slip_m",),
          doc="Largest drop below the wires since the pick-up, up to the decision, m."),
    Field("max_spin", "float", result=("max_spin_rad_s",),
          doc="Largest angular speed of the part since the pick-up, up to the decision, "
              "rad/s (a part caught after tipping spun fast)."),
    Field("t_pickup", "float", -1.0, result=("t_pickup_s",),
          doc="Time of the pick-up (the tips carry the part, verdicts.py), s; -1: not picked "
              "up (up to the decision)."),
    Field("pickup_run", "int", 0,
          doc="Steps in a row the bed has carried no more than the pick-up's share of its "
              "resting load, up to the pick-up."),
    Field("pickup_height", "float", result=("pickup_height_m",),
          doc="How far the wires closed in on the part before they carried it (its height "
              "relative to them at the end of settling less that at the pick-up), m."),
    Field("fail_speed", "vec2", result=("fail_spin_rad_s", "fail_drop_m_s"),
          doc="At the failure: the part's angular speed (rad/s) and its speed downwards "
              "relative to the hooks (m/s); 0 without a failure."),
    Field("max_lean_yaw", "vec2", result=("max_lean_rad", "max_yaw_rad"),
          doc="Largest lean (tip of the vertical) and yaw (turn about it) of that rotation "
              "(verdicts.lean_yaw) up to the decision, rad."),
    Field("rise", "float", result=("rise_m",),
          doc="The part's rise above its settled height at the last judged step, m."),
    Field("pen_wire", "float", from_start=True, result=("pen_wire_m",),
          doc="Deepest part-wire penetration up to the decision, m."),
    Field("pen_bed", "float", from_start=True, result=("pen_bed_m",),
          doc="Deepest part-bed penetration up to the decision, m."),
    Field("ref_rel", "float", from_start=True,
          doc="Height of the part relative to the wires at the end of settling, m."),
    Field("ref_z", "float", from_start=True, doc="The part's height at the end of settling, m."),
    Field("ref_quat", "vec4", (1.0, 0.0, 0.0, 0.0), from_start=True,
          doc="The part's orientation at the end of settling (w, x, y, z)."),
    Field("overflow", "int", 0, from_start=True,
          doc="mujoco_warp overflow bits up to the decision (exported: only those that make "
              "a world untrusted, warp_batch.overflow_mask)."),
    Field("win_n", "int", -1,
          doc="Steps of the early success rule's open window since its sample (-1: closed)."),
    Field("win_pos", "vec3",
          doc="The window's sample: position relative to the hooks (x, y, height relative to "
              "the wires), m (a closed window's state is all zeros)."),
    Field("win_quat", "vec4", doc="The window's sample: orientation."),
    Field("win_max", "vec4",
          doc="Largest change of that position (m), rotation (rad), speed relative to the "
              "hooks (m/s) and angular speed (rad/s) in the window so far."),
    Field("wire_z0", "float", exported=False,
          doc="Mean height of the wires at the start, m (from the grasp's hooks)."),
    Field("rest_load", "float", 1.0, exported=False,
          doc="The bed's load under the part at rest, N: its weight (a trial's density), in "
              "powder with the carrier's (variations.rest_loads); the pick-up's reference."),
)
"""The per-world state, in row order within each kind."""

BY_NAME = {f.name: f for f in FIELDS}
NAMES = tuple(f.name for f in FIELDS)
EXPORTED = tuple(f for f in FIELDS if f.exported)


def rows(kind: str) -> tuple:
    """The fields of one kind, in their row order."""
    return tuple(f for f in FIELDS if f.kind == kind)


Row = type("Row", (), {"__module__": __name__, "__doc__": (
    "Each field's row in its kind's array, as an attribute of the field's name (``Row.max_slip``: "
    "the row of ``max_slip`` in the floats). The kernels index the per-world state by these."),
    **{f.name: i for kind in KINDS for i, f in enumerate(rows(kind))}})


def start_values(start=None) -> dict:
    """Kind -> (rows, *shape) host array: the values a world starts a grasp with, row by row;
    a field ``from_start`` takes ``start``'s first world's (a ``types.LiveState``, or None)."""
    out = {}
    for kind, (shape, dtype) in KINDS.items():
        vals = [np.broadcast_to(np.asarray(getattr(start, f.name)[0]
                                           if start is not None and f.from_start else f.reset,
                                           dtype), shape) for f in rows(kind)]
        out[kind] = np.array(vals, dtype).reshape((len(vals),) + shape)
    return out


def unpack(groups: dict) -> dict:
    """Name -> (n, *shape) host array (int64 / float64) from kind -> (rows, n, *shape) arrays
    (a Warp pool's ``world_<kind>`` or per-grasp results, read back)."""
    out = {}
    for kind, (_, dtype) in KINDS.items():
        for i, f in enumerate(rows(kind)):
            out[f.name] = np.asarray(groups[kind][i], dtype)
    return out


class HostState:
    """The per-world state of ``nworld`` worlds as host arrays, one attribute per
    :data:`FIELDS` entry ((nworld, *shape), int64 / float64), at their reset values.

    Parameters
    ----------
    nworld : int
    """

    STATE = NAMES

    def __init__(self, nworld: int):
        for f in FIELDS:
            setattr(self, f.name, f.host(nworld))

    @property
    def steady(self) -> np.ndarray:
        """(nworld,) bool: decided a success by the early success rule."""
        return self.finish == Finish.STEADY

    def decided(self) -> np.ndarray:
        """(nworld,) bool: worlds whose verdict is decided (frozen from here on): failed, or
        proven a success by the early success rule (or at their lift's end)."""
        return (self.code != UNDECIDED) | (self.finish != Finish.RUNNING)

    def values(self) -> dict:
        """Name -> array of every field (the arrays themselves, not copies)."""
        return {name: getattr(self, name) for name in NAMES}

    def load(self, live) -> None:
        """Take every exported field from a hand-over (a ``types.LiveState`` of these worlds,
        in this state's world order); the others keep their values (on a fresh state: their
        reset values)."""
        for f in EXPORTED:
            getattr(self, f.name)[:] = getattr(live, f.name)
