"""Settling once per part: every world starts its lift from one world's settled state. Pure.

While settling the hooks hold still with their tips ``tip_gap`` below the part and their wires
outside its outline, so nothing touches the part but the bed, and the settle is the same in every
world. One world is settled (its hooks anywhere: they touch nothing) and its state at the end of
settling (positions, velocities, solver warm start, time, verdict references) becomes every
world's start. That holds as long as the part moved less than the gap while settling; if it
moved more (a part that tips over on the bed), a hook may have touched it in some world, and
every world settles on its own (:func:`settled_start_holds`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Share of the tip gap the settling part may move for its state to stand for every world's: a
# margin for the contacts' solver softness.
SETTLE_MOVE_FRACTION = 0.5


def settle_steps(settle_s: float, timestep_s: float) -> int:
    """Steps of the settle phase: those whose time after the step, ``(s + 1) * timestep``,
    is at most ``settle_s`` (the verdict rule's, ``verdicts.StepwiseTracker``)."""
    t = (np.arange(int(settle_s / timestep_s) + 2) + 1) * timestep_s
    return int(np.count_nonzero(t <= settle_s))


def part_radius_m(geom_pos, geom_rbound) -> float:
    """Radius about the part's body origin within which all of it lies, m: the largest
    ``|geom_pos| + geom_rbound`` of its geoms ((g, 3) and (g,) in the body frame)."""
    return float(np.max(np.linalg.norm(np.asarray(geom_pos), axis=1) + np.asarray(geom_rbound)))


def displacement_bound_m(qpos_part, qpos0_part, radius_m: float) -> float:
    """Upper bound of how far any point of the part moved between two free-joint poses
    (7,) (x, y, z, qw, qx, qy, qz), m: the origin's displacement plus the rotation's chord
    at the part's radius."""
    p, p0 = np.asarray(qpos_part, float), np.asarray(qpos0_part, float)
    w = abs(float(np.dot(p[3:7], p0[3:7])))
    angle = 2.0 * np.arccos(min(w, 1.0))
    return float(np.linalg.norm(p[:3] - p0[:3]) + 2.0 * np.sin(0.5 * angle) * radius_m)


def settled_start_holds(moved_m: float, tip_gap_m: float) -> bool:
    """Whether one world's settled state stands for every world's: the part moved less than
    :data:`SETTLE_MOVE_FRACTION` of the tip gap while settling (then no hook can have touched
    it in any world)."""
    return bool(moved_m < SETTLE_MOVE_FRACTION * tip_gap_m)


def broadcast(live, n: int):
    """A one-world ``types.LiveState`` repeated for worlds ``0..n-1``."""
    rows = np.zeros(n, np.int64)
    out = live.take(rows)
    return dataclasses.replace(out, worlds=np.arange(n))
