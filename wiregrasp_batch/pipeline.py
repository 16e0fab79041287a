"""The one path from an STL file to validated grasps, used by every command.

``split_bodies`` reads a file and tells its bodies apart (one part per body, or the whole file
as one); ``prepare`` plans a part (a body, the whole file, or given placements), picks the
grasps to validate, computes their hook poses and the part's convex pieces; ``validate`` builds
the scene and runs the lift; ``rank`` runs perturbed trials of the grasps to rank and scores
them. ``plan``, ``run``, ``validate``, ``sweep`` and ``bench`` all go through these functions.
Reads the STL (and the decomposition cache); writes nothing else. Long stages report to an
optional ``progress`` callback (``wiregrasp_batch.progress``).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from wiregrasp_batch.params import Config
from wiregrasp_batch.planning.hooks import HookPoses
from wiregrasp_batch.progress import emit

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Body:
    """One part of an STL file: a body of it, or the whole file.

    Attributes
    ----------
    path : str
        The file.
    index : int or None
        The body's index among the file's bodies (``planning.bodies.find_bodies`` order);
        None: the whole file is the part (a file of one body, or ``--bodies merged``).
    count : int
        Bodies the file is planned as (1 for the whole file).
    sha256 : str
        The whole file's content sha256, or for a body its own mesh hash
        (``planning.bodies.body_hash``: equal for exact translated copies).
    file_sha256 : str
        The file's content sha256.
    triangles : (n, 3, 3) float64
        The part's triangles, file units.
    units : str
        Unit to read them in: for a body the unit of the whole file ('auto' decided on the
        file's extents, so that every body of a plate reads alike); 'auto' stays for the whole
        file.
    n_shells : int
        Connected shells of the part (a body holds the shells nested inside it).
    encoding : str
        'binary' or 'ascii'.
    read_s : float
        Seconds spent reading the file (and splitting it).
    """

    path: str
    index: int | None
    count: int
    sha256: str
    file_sha256: str
    triangles: np.ndarray
    units: str
    n_shells: int = 1
    encoding: str = "binary"
    read_s: float = 0.0

    @property
    def name(self) -> str:
        """'body_K' for a body, '' for the whole file (the output sub-folder's name)."""
        return "" if self.index is None else f"body_{self.index}"


def split_bodies(path: str, config: Config) -> list:
    """Read an STL file and return its parts: one :class:`Body` per body with
    ``config.plan.bodies == 'split'`` and several bodies, else the whole file as one.

    Slivers (``planning.bodies.MIN_BODY_FRACTION`` of the largest body) are no parts of their
    own; with one body left the whole file, slivers included, is the part, exactly as merged.
    """
    from wiregrasp_batch.planning import bodies as bodies_mod
    from wiregrasp_batch.planning.loading import read_stl
    from wiregrasp_batch.planning.part import detect_units
    from wiregrasp_batch.planning.plan import check_scale

    t0 = time.perf_counter()
    raw = read_stl(path)
    check_scale(path, raw.triangles, config.plan.units)  # before any mesh work
    whole = Body(path=path, index=None, count=1, sha256=raw.sha256, file_sha256=raw.sha256,
                 triangles=raw.triangles, units=config.plan.units, encoding=raw.encoding)
    if config.plan.bodies == "merged":
        return [dataclasses.replace(whole, read_s=time.perf_counter() - t0)]
    split = bodies_mod.find_bodies(raw.triangles)
    if len(split.bodies) <= 1:
        return [dataclasses.replace(whole, n_shells=int(split.n_shells.sum()) if len(
            split.bodies) else 1, read_s=time.perf_counter() - t0)]
    units = config.plan.units
    if units == "auto":
        units = detect_units(np.ptp(raw.triangles.reshape(-1, 3), axis=0))
    if split.slivers:
        log.warning("%d slivers ignored (each below %g %% of the largest body's %s)",
                    len(split.slivers), 100 * bodies_mod.MIN_BODY_FRACTION, split.measure)
    read_s = time.perf_counter() - t0
    out = []
    for k, idx in enumerate(split.bodies):
        tris = raw.triangles[idx]
        out.append(Body(path=path, index=k, count=len(split.bodies),
                        sha256=bodies_mod.body_hash(tris), file_sha256=raw.sha256,
                        triangles=tris, units=units, n_shells=int(split.n_shells[k]),
                        encoding=raw.encoding, read_s=read_s))
    return out


def plan_body(body: Body, config: Config):
    """Plan one part of a file (a :class:`Body`) at ``config.plan``. Returns the Plan."""
    from wiregrasp_batch.planning.plan import plan_part

    params = config.plan
    if body.units != params.units:
        params = dataclasses.replace(params, units=body.units)
    p = plan_part(body.path, body.triangles, params)
    p.timings_s["read"] = body.read_s
    return p


@dataclass(frozen=True)
class Prepared:
    """A part ready to validate.

    Attributes
    ----------
    path : str
        The STL file.
    sha256 : str
        Hex digest of its bytes (for a body of it: the body's own mesh hash, see
        :class:`Body`).
    part : planning.part.Part
        The metric part.
    poses : HookPoses
        The k grasps to validate.
    indices : (k, 4) int or None
        Candidate indices of those grasps (None for given placements).
    plan : planning.plan.Plan or None
        The plan (None for given placements, or when dropped to send the rest elsewhere).
    n_valid : int or None
        Every valid quadruple of the plan (for given placements: every given grasp), of which
        ``poses`` may be a seeded subset.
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
    body : Body or None
        The part of the file that was planned (None for given placements).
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
    body: Body | None = None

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
    """Read an STL file and plan it whole at ``config.plan``. Returns (RawMesh, Plan)."""
    from wiregrasp_batch.planning.plan import plan_file

    return plan_file(path, config.plan)


def prepare(path: str, config: Config, placements=None, cache_dir=None, decompose: bool = True,
            on_plan=None, body: Body | None = None, progress=None) -> Prepared:
    """Plan ``path`` (or one body of it) and get its grasps ready to validate.

    Parameters
    ----------
    path : str
        STL file.
    config : Config
        ``plan`` settings, and ``sim.max_combinations`` / ``sim.seed`` for the subset.
    placements : ((k, 4, 2), (k, 4, 2)) float, optional
        Given hook positions (m, part frame) and inward directions: validated instead of the
        plan's quadruples (the part is not planned); ``sim.max_combinations`` takes a seeded
        subset of them too.
    cache_dir : str, optional
        Decomposition cache (default: ``cache.default_cache_dir()``).
    decompose : bool
        Compute the convex pieces (skipped anyway when there is no grasp to validate).
    on_plan : callable(Body, Plan), optional
        Called as soon as the plan exists (before the decomposition), e.g. to write plan.json.
    body : Body, optional
        The part of the file to plan (from :func:`split_bodies`); default: the whole file.
    progress : callable(ProgressEvent), optional
        Told when the decomposition starts and ends (``wiregrasp_batch.progress``).
    """
    from wiregrasp_batch.physics.cache import decompose_part

    t0 = time.perf_counter()
    if placements is None:
        prep = _planned(path, config, on_plan, body)
    else:
        prep = _given(path, config, placements)
    timings = {"plan": time.perf_counter() - t0}
    if not decompose or prep.n_grasps == 0:
        return dataclasses.replace(prep, timings_s=timings)
    t0 = time.perf_counter()
    info = {}
    emit(progress, "decompose", 0, 1)
    pieces, hit = decompose_part(prep.part, config.scene, cache_dir, info)
    emit(progress, "decompose", 1, 1, label="cached" if hit else "")
    timings["decompose"] = time.perf_counter() - t0
    return dataclasses.replace(prep, pieces=pieces, decomposition_cached=hit,
                               decompose_cold_s=info.get("compute_s"), timings_s=timings)


def _planned(path, config: Config, on_plan, body) -> Prepared:
    from wiregrasp_batch.planning.hooks import hook_poses

    t0 = time.perf_counter()
    if body is None:
        body = split_bodies(path, dataclasses.replace(
            config, plan=dataclasses.replace(config.plan, bodies="merged")))[0]
    p = plan_body(body, config)
    p.timings_s["total"] = time.perf_counter() - t0 + body.read_s
    if on_plan is not None:
        on_plan(body, p)
    c = p.candidates
    everything = Prepared(path=path, sha256=body.sha256, part=p.part,
                          poses=hook_poses(c.xy_m, c.dir_xy, p.quadruples),
                          indices=p.quadruples, plan=p,
                          n_valid=p.n_valid_quadruples or len(p.quadruples),
                          n_candidates=int(c.usable.sum()), body=body)
    return everything.subset(config.sim.max_combinations, config.sim.seed)


def _given(path, config: Config, placements) -> Prepared:
    from wiregrasp_batch.planning.hooks import poses_from_placements
    from wiregrasp_batch.planning.loading import read_stl
    from wiregrasp_batch.planning.part import make_part
    from wiregrasp_batch.planning.plan import check_scale

    raw = read_stl(path)
    check_scale(path, raw.triangles, config.plan.units)
    part = make_part(raw.triangles, config.plan.units, config.plan.orientation)
    given = Prepared(path=path, sha256=raw.sha256, part=part,
                     poses=poses_from_placements(placements), n_valid=len(placements[0]))
    return given.subset(config.sim.max_combinations, config.sim.seed)


def validate(prepared: Prepared, config: Config, cache_dir=None, progress=None):
    """Lift every grasp of ``prepared`` (``physics.validate.validate_grasps``). Returns a
    ``Validation``. ``progress``: told of the compile and the grasps decided."""
    from wiregrasp_batch.physics.validate import validate_grasps

    v = validate_grasps(prepared.part, prepared.poses, config, cache_dir, prepared.pieces,
                        progress=progress)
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


def rank(prepared: Prepared, nominal, config: Config, cache_dir=None, every: bool = False,
         progress=None) -> Ranking | None:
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
    progress : callable(ProgressEvent), optional
        Told of the trials' compile and validation, as ``validate`` is.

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
        var = trials.trial_variation(draws, len(grasps), config.scene.tip_gap_mm * 1e-3)
        v = validate_grasps(prepared.part, trials.trial_poses(poses, draws, centre), config,
                            cache_dir, prepared.pieces, progress=progress, variation=var)
        code, tilt_rad, slip_m = (a.reshape(-1, k) for a in (
            v.result.code, v.result.max_tilt_rad, v.result.max_slip_m))
    scores = ranking.score_trials(grasps, code, tilt_rad, slip_m, fall_m, tilt)
    return Ranking(scores=scores, trials=k, validation=v, wall_s=time.perf_counter() - t0)
