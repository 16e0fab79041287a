"""The one path from an STL file to validated grasps, used by every command.

``prepare`` reads and plans a part (or takes given placements), picks the grasps to validate,
computes their hook poses and the part's convex pieces; ``validate`` builds the scene and runs
the lift. ``run``, ``validate``, ``sweep`` and ``bench`` all go through these two functions.
Reads the STL (and the decomposition cache); writes nothing else.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from wiregrasp_batch.params import Config
from wiregrasp_batch.planning.hooks import HookPoses


@dataclass(frozen=True)
class Prepared:
    """A part ready to validate.

    Attributes
    ----------
    path : str
        The STL file.
    sha256 : str
        Hex digest of its bytes.
    part : planning.part.Part
        The metric part.
    poses : HookPoses
        The k grasps to validate.
    indices : (k, 4) int or None
        Candidate indices of those grasps (None for given placements).
    plan : planning.plan.Plan or None
        The plan (None for given placements, or when dropped to send the rest elsewhere).
    n_valid : int or None
        Every valid quadruple of the plan, of which ``poses`` may be a seeded subset.
    n_candidates : int or None
        Usable candidate points of the plan.
    pieces : list of ((v, 3) float, (f, 3) int) or None
        Convex pieces, m (None when not decomposed: no grasp to validate, or not asked for).
    decomposition_cached : bool
        Whether the pieces came from the cache.
    decompose_cold_s : float or None
        CoACD's wall time for this part when its cache entry was made, s (None if unknown).
    timings_s : dict
        Seconds per stage: 'plan', 'decompose'.
    """

    path: str
    sha256: str
    part: object
    poses: HookPoses
    indices: np.ndarray | None = None
    plan: object = None
    n_valid: int | None = None
    n_candidates: int | None = None
    pieces: list | None = None
    decomposition_cached: bool = False
    decompose_cold_s: float | None = None
    timings_s: dict = field(default_factory=dict)

    @property
    def n_grasps(self) -> int:
        return len(self.poses.xy_m)

    def subset(self, max_combinations: int | None, seed: int = 0) -> Prepared:
        """The same part with a reproducible random subset of its grasps (all if None)."""
        from wiregrasp_batch.planning.quadruples import select_subset

        sel = select_subset(self.n_grasps, max_combinations, seed)
        return dataclasses.replace(
            self, poses=HookPoses(self.poses.xy_m[sel], self.poses.yaw_rad[sel]),
            indices=None if self.indices is None else self.indices[sel])


def plan(path: str, config: Config):
    """Read an STL file and plan it at ``config.plan``. Returns (RawMesh, Plan)."""
    from wiregrasp_batch.planning.plan import plan_file

    return plan_file(path, config.plan)


def prepare(path: str, config: Config, placements=None, cache_dir=None, decompose: bool = True,
            on_plan=None) -> Prepared:
    """Plan ``path`` and get its grasps ready to validate.

    Parameters
    ----------
    path : str
        STL file.
    config : Config
        ``plan`` settings, and ``sim.max_combinations`` / ``sim.seed`` for the subset.
    placements : ((k, 4, 2), (k, 4, 2)) float, optional
        Given hook positions (m, part frame) and inward directions: validated instead of the
        plan's quadruples (the part is not planned).
    cache_dir : str, optional
        Decomposition cache (default: ``cache.default_cache_dir()``).
    decompose : bool
        Compute the convex pieces (skipped anyway when there is no grasp to validate).
    on_plan : callable(RawMesh, Plan), optional
        Called as soon as the plan exists (before the decomposition), e.g. to write plan.json.
    """
    from wiregrasp_batch.physics.cache import decompose_part

    t0 = time.perf_counter()
    if placements is None:
        prep = _planned(path, config, on_plan)
    else:
        prep = _given(path, config, placements)
    timings = {"plan": time.perf_counter() - t0}
    if not decompose or prep.n_grasps == 0:
        return dataclasses.replace(prep, timings_s=timings)
    t0 = time.perf_counter()
    info = {}
    pieces, hit = decompose_part(prep.part, config.scene, cache_dir, info)
    timings["decompose"] = time.perf_counter() - t0
    return dataclasses.replace(prep, pieces=pieces, decomposition_cached=hit,
                               decompose_cold_s=info.get("compute_s"), timings_s=timings)


def _planned(path, config: Config, on_plan) -> Prepared:
    from wiregrasp_batch.planning.hooks import hook_poses

    t0 = time.perf_counter()
    raw, p = plan(path, config)
    p.timings_s["total"] = time.perf_counter() - t0
    if on_plan is not None:
        on_plan(raw, p)
    c = p.candidates
    everything = Prepared(path=path, sha256=raw.sha256, part=p.part,
                          poses=hook_poses(c.xy_m, c.dir_xy, p.quadruples),
                          indices=p.quadruples, plan=p, n_valid=len(p.quadruples),
                          n_candidates=int(c.usable.sum()))
    return everything.subset(config.sim.max_combinations, config.sim.seed)


def _given(path, config: Config, placements) -> Prepared:
    from wiregrasp_batch.planning.hooks import poses_from_placements
    from wiregrasp_batch.planning.loading import read_stl
    from wiregrasp_batch.planning.part import make_part

    raw = read_stl(path)
    part = make_part(raw.triangles, config.plan.units, config.plan.orientation)
    return Prepared(path=path, sha256=raw.sha256, part=part,
                    poses=poses_from_placements(placements))


def validate(prepared: Prepared, config: Config, cache_dir=None):
    """Lift every grasp of ``prepared`` (``physics.validate.validate_grasps``). Returns a
    ``Validation``."""
    from wiregrasp_batch.physics.validate import validate_grasps

    v = validate_grasps(prepared.part, prepared.poses, config, cache_dir, prepared.pieces)
    if prepared.pieces is not None:
        v.decomposition_cached = prepared.decomposition_cached
    return v
