"""The one path from an STL file to validated grasps, used by every command.

``prepare`` reads and plans a part (or takes given placements), picks the grasps to validate,
computes their hook poses and the part's convex pieces; ``validate`` builds the scene and runs
the lift; ``rank`` runs perturbed trials of the grasps to rank and scores them. ``run``,
``validate``, ``sweep`` and ``bench`` all go through these functions. Reads the STL (and the
decomposition cache); writes nothing else.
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


@dataclass
class Ranking:
    """The trials of the ranked grasps and their scores.

    Attributes
    ----------
    scores : physics.ranking.GraspScores
        Per ranked grasp (``scores.grasp``: its index among the validated grasps), with the
        ranking ``scores.order``.
    trials : int
        Trials K per grasp.
    validation : physics.validate.Validation or None
        The lift of every trial (G * K worlds, grasp-major: world ``g * K + k``), None when
        there was no grasp to rank.
    wall_s : float
        Seconds the trials took (drawing, lifting and scoring).
    """

    scores: object
    trials: int
    validation: object
    wall_s: float


def rank(prepared: Prepared, nominal, config: Config, cache_dir=None,
         every: bool = False) -> Ranking | None:
    """Run ``config.trials.trials`` perturbed trials of the grasps to rank and score them.

    The grasps to rank: with ``every``, all of ``prepared``'s (``validate``, failing ones
    included); else its nominal successes, at most ``--rank-top`` of them, largest nominal
    margin first. Every trial of every grasp is one world of one validation.

    Parameters
    ----------
    prepared : Prepared
    nominal : physics.validate.Validation
        The nominal validation of ``prepared``'s grasps.
    config : Config

    Returns None when the ranking is off (``--trials 0``).
    """
    from wiregrasp_batch.physics import ranking, trials
    from wiregrasp_batch.physics.validate import validate_grasps

    tp, sim = config.trials, config.sim
    if tp.trials == 0:
        return None
    t0 = time.perf_counter()
    fall_m, tilt = sim.fall_threshold_mm * 1e-3, np.radians(sim.tilt_threshold_deg)
    r = nominal.result
    grasps = (np.arange(len(r.code)) if every else
              ranking.nominal_candidates(r.code, r.max_tilt_rad, r.max_slip_m, fall_m, tilt,
                                         tp.rank_top))
    k = tp.trials
    v = None
    code = tilt_rad = slip_m = np.zeros((0, k))
    if len(grasps):
        bounds = prepared.part.bounds_m
        draws = trials.draw_trials(tp, k, bounds[1] - bounds[0])
        centre = nominal.mjm.body_ipos[nominal.info.part_body][:2]
        poses = HookPoses(prepared.poses.xy_m[grasps], prepared.poses.yaw_rad[grasps])
        v = validate_grasps(prepared.part, trials.trial_poses(poses, draws, centre), config,
                            cache_dir, prepared.pieces,
                            trials.trial_variation(draws, len(grasps),
                                                   config.scene.tip_gap_mm * 1e-3))
        code, tilt_rad, slip_m = (a.reshape(-1, k) for a in (
            v.result.code, v.result.max_tilt_rad, v.result.max_slip_m))
    scores = ranking.score_trials(grasps, code, tilt_rad, slip_m, fall_m, tilt)
    return Ranking(scores=scores, trials=k, validation=v, wall_s=time.perf_counter() - t0)
