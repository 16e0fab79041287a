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
from wiregrasp_batch.physics import race, ranking, trials
from wiregrasp_batch.physics.cache import decompose_part, true_colliders
from wiregrasp_batch.physics.colliders import Hooks, unique_hooks
from wiregrasp_batch.physics.validate import validate_grasps
from wiregrasp_batch.planning import bodies as bodies_mod
from wiregrasp_batch.planning.budget import check_budget
from wiregrasp_batch.planning.copies import find_copies, move_plan, move_poses, part_motion
from wiregrasp_batch.planning.hooks import (
    HookPoses,
    hook_geometry,
    hook_poses,
    poses_from_placements,
)
from wiregrasp_batch.planning.loading import read_stl
from wiregrasp_batch.planning.part import UNIT_TO_M, detect_units, make_part
from wiregrasp_batch.planning.plan import check_scale, plan_file, plan_part
from wiregrasp_batch.planning.quadruples import select_subset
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
        Connected shells of the part (a body holds the shells in contact with each other and
        the shells nested inside them).
    encoding : str
        'binary' or 'ascii'.
    read_s : float
        Seconds spent reading the file (and splitting it).
    shells : tuple of int
        The file's shells that make the part (numbered in the order of their first triangle).
    contacts : tuple of planning.contact.Contact
        The pairs of those shells in contact (their surfaces crossing or within
        ``--fuse-gap-mm``), which made them one part.
    fused : str or None
        'union': ``triangles`` are the union of the part's crossing closed shells (their
        overlap counted once) and its other shells; 'shells': crossing shells kept side by
        side (the union failed); None: the file's own triangles.
    copy_of : int or None
        The earlier body of the file this one is a copy of (the same shape translated, and
        perhaps turned about z): its plan and validation are that body's, moved by ``motion``.
    motion : planning.copies.Motion or None
        The motion taking body ``copy_of`` onto this one, file units.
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
    shells: tuple = ()
    contacts: tuple = ()
    fused: str | None = None
    copy_of: int | None = None
    motion: object = None

    @property
    def name(self) -> str:
        """'body_K' for a body, '' for the whole file (the output sub-folder's name)."""
        return "" if self.index is None else f"body_{self.index}"


def split_bodies(path: str, config: Config, whole_file: bool = False) -> list:
    """Read an STL file and return its parts: one :class:`Body` per body with
    ``config.plan.bodies == 'split'`` and several bodies, else the whole file as one.

    Shells in contact (surfaces crossing or within ``--fuse-gap-mm``) are one body, their
    crossing closed shells joined into one solid. Slivers (``planning.bodies.MIN_BODY_FRACTION``
    of the largest body) are no parts of their own; with one body left the whole file, slivers
    included, is the part. A body that is a copy of an earlier one says so (``copy_of``,
    ``motion``). ``whole_file``: a file of several bodies is one part too, its triangles as
    they are (:func:`whole_part`).
    """
    t0 = time.perf_counter()
    cap = config.plan.max_triangles
    raw = read_stl(path, cap)  # a binary file over the cap: from its header, unread
    check_scale(path, raw.triangles, config.plan.units)  # before any mesh work
    whole = Body(path=path, index=None, count=1, sha256=raw.sha256, file_sha256=raw.sha256,
                 triangles=raw.triangles, units=config.plan.units, encoding=raw.encoding)
    if config.plan.bodies == "merged":
        return [dataclasses.replace(whole, read_s=time.perf_counter() - t0)]
    units = config.plan.units
    if units == "auto":
        units = detect_units(np.ptp(raw.triangles.reshape(-1, 3), axis=0))
    gap = config.plan.fuse_gap_mm * 1e-3 / UNIT_TO_M[units]
    split = bodies_mod.find_bodies(raw.triangles, gap=gap, check=lambda n, shells: (
        check_budget(path, n, shells, cap)))  # the shells counted, before the work on them
    if len(split.bodies) <= 1:
        if not split.bodies:
            return [dataclasses.replace(whole, read_s=time.perf_counter() - t0)]
        tris = raw.triangles
        if split.triangles[0] is not None:  # crossing shells joined: the union and slivers
            tris = np.concatenate([split.triangles[0]] + [raw.triangles[s]
                                                          for s in split.slivers])
        return [dataclasses.replace(whole, triangles=tris, n_shells=int(split.n_shells[0]),
                                    shells=tuple(split.shells[0]),
                                    contacts=tuple(split.contacts[0]), fused=split.fused[0],
                                    read_s=time.perf_counter() - t0)]
    if whole_file:
        return [dataclasses.replace(whole, read_s=time.perf_counter() - t0)]
    if split.slivers:  # with one body they are part of it (above)
        log.warning("%d slivers ignored (each below %g %% of the largest body's %s)",
                    len(split.slivers), 100 * bodies_mod.MIN_BODY_FRACTION, split.measure)
    parts = [raw.triangles[idx] if split.triangles[k] is None else split.triangles[k]
             for k, idx in enumerate(split.bodies)]
    copies = find_copies(parts)
    read_s = time.perf_counter() - t0
    out = []
    for k, tris in enumerate(parts):
        out.append(Body(path=path, index=k, count=len(split.bodies),
                        sha256=bodies_mod.body_hash(tris), file_sha256=raw.sha256,
                        triangles=tris, units=units, n_shells=int(split.n_shells[k]),
                        encoding=raw.encoding, read_s=read_s, shells=tuple(split.shells[k]),
                        contacts=tuple(split.contacts[k]), fused=split.fused[k],
                        copy_of=copies[k][0], motion=copies[k][1]))
    return out


def whole_part(path: str, config: Config) -> Body:
    """The whole file as one part: a file of one body as ``plan`` and ``run`` make it (its
    crossing shells joined, :func:`split_bodies`), a file of several its triangles as they are
    (as ``--bodies merged`` reads any file)."""
    return split_bodies(path, config, whole_file=True)[0]


def body_part(body: Body, config: Config):
    """The metric part (``planning.part.Part``) of a :class:`Body`, as :func:`plan_body` makes
    it: its triangles in its units, in ``config.plan.orientation``."""
    return make_part(body.triangles, body.units, config.plan.orientation)


def plan_body(body: Body, config: Config):
    """Plan one part of a file (a :class:`Body`) at ``config.plan``. Returns the Plan."""
    params = config.plan
    if body.units != params.units:
        params = dataclasses.replace(params, units=body.units)
    p = plan_part(body.path, body.triangles, params)
    p.timings_s["read"] = body.read_s
    return p


def copy_motion(body: Body, first_part):
    """The part-frame motion (``planning.copies.PartMotion``) that takes the part of body
    ``body.copy_of`` (``first_part``) onto ``body``'s."""
    return part_motion(body.motion, first_part.scale_to_m, first_part.transform)


def move_plan_to(plan, body: Body):
    """The plan of body ``body.copy_of`` moved onto its copy ``body`` (its ``moved_by`` set):
    the copy is not planned again."""
    m = copy_motion(body, plan.part)
    return dataclasses.replace(move_plan(plan, m), moved_by=m, timings_s={})


@dataclass(frozen=True)
class NotLifted:
    """Grasps left out of the lift because a wire or tip of theirs starts inside the convex
    pieces, after the pieces were refined at the hooks (``physics.colliders``): lifted, the
    part would start pushed by a hook, and its verdict would be the collider's, not the
    part's.

    Attributes
    ----------
    ids : (e,) int64
        Their numbers (as :attr:`Prepared.ids`).
    indices : (e, 4) int or None
        Their candidate indices (None for given placements).
    poses : HookPoses
    depth_m : (e,) float
        How deep their worst wire or tip starts inside the pieces, m.
    bulge_m : (e,) float
        The pieces' largest bulge past the part near their hooks, m.
    reasons : tuple of str
        Why the refinement left them so.
    """

    ids: np.ndarray
    indices: np.ndarray | None
    poses: HookPoses
    depth_m: np.ndarray
    bulge_m: np.ndarray
    reasons: tuple

    def __len__(self) -> int:
        return len(self.ids)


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
    grasp_ids : (k,) int or None
        Each grasp's identity, the number a user quotes: its index in the plan's quadruples
        (plan.json's ``quadruples``, ``--export-grasp K``), or for given placements its index
        in the grasps file. None: ``0..k-1`` (see :attr:`ids`).
    plan : planning.plan.Plan or None
        The plan (None for given placements, or when dropped to send the rest elsewhere).
    n_valid : int or None
        Every valid quadruple of the plan (for given placements: every given grasp), of which
        ``poses`` may be a seeded subset.
    n_candidates : int or None
        Usable candidate points of the plan.
    pieces : list of ((v, 3) float, (f, 3) int) or None
        Convex pieces, m, made true at the bed and the hooks (``colliders``); None when not
        decomposed (no grasp to validate, or not asked for).
    decomposition_cached : bool
        Whether the pieces came from the cache.
    decompose_cold_s : float or None
        CoACD's wall time for this part when its cache entry was made, s (None if unknown).
    timings_s : dict
        Seconds per stage: 'plan', 'decompose', 'colliders'.
    body : Body or None
        The part of the file that was planned (None for given placements).
    colliders : physics.colliders.Colliders or None
        The pieces checked at the bed and the hooks and made true there (``pieces`` are its
        pieces); None when not decomposed.
    colliders_cached : bool
        Whether that came from the cache.
    not_lifted : NotLifted or None
        The grasps of the subset that still start inside the convex pieces: not among
        ``poses``, not lifted (None: none).
    """

    path: str
    sha256: str
    part: object
    poses: HookPoses
    indices: np.ndarray | None = None
    grasp_ids: np.ndarray | None = None
    plan: object = None
    n_valid: int | None = None
    n_candidates: int | None = None
    pieces: list | None = None
    decomposition_cached: bool = False
    decompose_cold_s: float | None = None
    timings_s: dict = field(default_factory=dict)
    body: Body | None = None
    colliders: object = None
    colliders_cached: bool = False
    not_lifted: NotLifted | None = None

    @property
    def n_grasps(self) -> int:
        return len(self.poses.xy_m)

    @property
    def ids(self) -> np.ndarray:
        """(k,) int64: each grasp's identity (:attr:`grasp_ids`, else ``0..k-1``)."""
        if self.grasp_ids is None:
            return np.arange(self.n_grasps, dtype=np.int64)
        return np.asarray(self.grasp_ids, np.int64)

    def subset(self, max_combinations: int | None, seed: int = 0) -> Prepared:
        """The same part with a reproducible random subset of its grasps (all if None)."""
        sel = select_subset(self.n_grasps, max_combinations, seed)
        return dataclasses.replace(
            self, poses=HookPoses(self.poses.xy_m[sel], self.poses.yaw_rad[sel]),
            indices=None if self.indices is None else self.indices[sel],
            grasp_ids=self.ids[sel])


def move_prepared(prep: Prepared, body: Body, plan) -> Prepared:
    """The prepared first copy ``prep`` moved onto its copy ``body``, whose plan ``plan``
    (:func:`move_plan_to`) gives the motion: part, grasps and convex pieces moved."""
    m = plan.moved_by
    pieces = None if prep.pieces is None else [(m.apply(v), f) for v, f in prep.pieces]
    cols = None if prep.colliders is None else prep.colliders.moved(m)
    out = None if prep.not_lifted is None else dataclasses.replace(
        prep.not_lifted, poses=move_poses(prep.not_lifted.poses, m))
    return dataclasses.replace(prep, sha256=body.sha256, part=plan.part,
                               poses=move_poses(prep.poses, m), plan=plan, pieces=pieces,
                               body=body, colliders=cols, not_lifted=out)


def move_validation(val, m):
    """A first copy's ``Validation`` moved onto a copy by the part-frame motion ``m``: the
    same verdicts, the hooks moved (its scene is still the first's: ``scene.xml`` is written
    with ``m``)."""
    return dataclasses.replace(val, poses=move_poses(val.poses, m))


def plan(path: str, config: Config):
    """Read an STL file and plan it whole at ``config.plan``. Returns (RawMesh, Plan)."""
    return plan_file(path, config.plan)


def prepare(path: str, config: Config, placements=None, cache_dir=None, decompose: bool = True,
            body: Body | None = None, progress=None, grasp_ids=None) -> Prepared:
    """Plan ``path`` (or one body of it) and get its grasps ready to validate: the seeded
    subset's hook poses (:func:`planned` or :func:`given`), the part's convex pieces made true
    at the bed and the hooks and the grasps that still start inside them set apart
    (:func:`make_ready`). A caller that writes the plan before the decomposition (``run``, the
    sweep) calls the two steps itself.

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
        Compute the convex pieces and make them true (skipped anyway when there is no grasp
        to validate).
    body : Body, optional
        The part of the file to plan (from :func:`split_bodies`); default: the whole file
        (:func:`whole_part`).
    progress : callable(ProgressEvent), optional
        Told when the decomposition starts and ends, and how CoACD's search goes
        (``wiregrasp_batch.progress``).
    grasp_ids : (k,) int, optional
        The given placements' numbers (a grasp file's own; default: their place, 0..k-1).
    """
    if placements is None:
        prep = planned(path, config, body)
    else:
        prep = given(path, config, placements, grasp_ids)
    return make_ready(prep, config, cache_dir, progress) if decompose else prep


def make_ready(prep: Prepared, config: Config, cache_dir=None, progress=None) -> Prepared:
    """The grasps of a planned (or given) ``prep`` made ready to validate: the part's convex
    pieces (the decomposition cache, or CoACD) made true at the bed and the hooks
    (``physics.colliders``, through the caches), and the grasps that still start inside them
    set apart (``not_lifted``); nothing to do when there is no grasp to validate. ``cache_dir``
    and ``progress`` as :func:`prepare` takes them."""
    if prep.n_grasps == 0:
        return prep
    timings = dict(prep.timings_s)
    t0 = time.perf_counter()
    info = {}
    emit(progress, "decompose", 0, 1)
    said = None if progress is None else (
        lambda text: emit(progress, "decompose", 0, 1, label=text))
    pieces, hit = decompose_part(prep.part, config.scene, cache_dir, info, said)
    timings["decompose"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    emit(progress, "decompose", 0, 1, label=f"{len(pieces)} pieces: made true at the bed and "
                                            f"the hooks")
    cols, cols_hit = true_colliders(prep.part, pieces, checked_hooks(prep, config), config.scene,
                                    cache_dir)
    timings["colliders"] = time.perf_counter() - t0
    emit(progress, "decompose", 1, 1, label=f"{len(cols.pieces)} pieces"
         + (" from the cache" if hit and cols_hit else ""))
    prep = dataclasses.replace(prep, pieces=cols.pieces, decomposition_cached=hit,
                               decompose_cold_s=info.get("compute_s"), timings_s=timings,
                               colliders=cols, colliders_cached=cols_hit)
    return leave_out_inside(prep)


def checked_hooks(prep: Prepared, config: Config) -> Hooks:
    """The hooks whose pieces are checked and made true for ``prep`` (:func:`part_hooks` of
    its plan, or of its given grasps)."""
    return part_hooks(prep.part, config, prep.plan, prep.poses)


def part_hooks(part, config: Config, plan=None, poses: HookPoses | None = None) -> Hooks:
    """The hooks whose pieces are checked and made true (``physics.colliders``): one per
    usable candidate point of ``plan`` (whatever subset is lifted, so that the pieces, and a
    grasp's verdict, do not depend on which other grasps were drawn), or without a plan one per
    distinct hook of the given grasps ``poses``, in their order."""
    if plan is not None:
        c = plan.candidates
        xy, d = c.xy_m[c.usable], c.dir_xy[c.usable]
    else:
        xy, d = unique_hooks(poses.xy_m, poses.yaw_rad)
    geo = hook_geometry(config.plan, config.scene, float(part.bounds_m[0, 2]))
    return Hooks(xy_m=np.asarray(xy, np.float64), dir_xy=np.asarray(d, np.float64),
                 wire_radius_m=geo.wire_radius_m, tip_length_m=geo.tip_length_m,
                 tip_z_m=geo.tip_z_m, wire_length_m=config.scene.wire_length_mm * 1e-3)


def true_pieces(part, config: Config, cache_dir=None, plan=None,
                poses: HookPoses | None = None) -> list:
    """The convex pieces a run lifts ``part`` on: CoACD's, made true at the bed and at the
    hooks of ``plan`` or ``poses`` (:func:`part_hooks`), through both caches."""
    pieces, _ = decompose_part(part, config.scene, cache_dir)
    cols, _ = true_colliders(part, pieces, part_hooks(part, config, plan, poses), config.scene,
                             cache_dir)
    return cols.pieces


def leave_out_inside(prep: Prepared) -> Prepared:
    """``prep`` less the grasps that still start inside its convex pieces (a wire or tip of
    theirs, after refinement), which go to ``not_lifted`` with their depth and reason."""
    depth, bulge, reasons = prep.colliders.grasp_figures(prep.poses.xy_m, prep.poses.yaw_rad)
    inside = depth > 0
    if not inside.any():
        return prep
    keep, out = np.flatnonzero(~inside), np.flatnonzero(inside)
    ids = prep.ids
    gone = NotLifted(ids=ids[out], indices=None if prep.indices is None else prep.indices[out],
                     poses=HookPoses(prep.poses.xy_m[out], prep.poses.yaw_rad[out]),
                     depth_m=depth[out], bulge_m=bulge[out],
                     reasons=tuple(reasons[k] or "" for k in out))
    return dataclasses.replace(
        prep, poses=HookPoses(prep.poses.xy_m[keep], prep.poses.yaw_rad[keep]),
        indices=None if prep.indices is None else prep.indices[keep], grasp_ids=ids[keep],
        not_lifted=gone)


def planned(path: str, config: Config, body: Body | None = None) -> Prepared:
    """``path`` (or one ``body`` of it, :func:`split_bodies`) planned: the seeded subset of its
    valid quadruples as hook poses, the plan kept (``Prepared.plan``), no convex pieces yet
    (:func:`make_ready`); ``timings_s`` holds the planning's seconds (``plan``)."""
    t0 = time.perf_counter()
    if body is None:
        body = whole_part(path, config)
    t1 = time.perf_counter()
    p = plan_body(body, config)
    p.timings_s["total"] = time.perf_counter() - t1 + body.read_s
    c = p.candidates
    everything = Prepared(path=path, sha256=body.sha256, part=p.part,
                          poses=hook_poses(c.xy_m, c.dir_xy, p.quadruples),
                          indices=p.quadruples, plan=p,
                          n_valid=p.n_valid_quadruples or len(p.quadruples),
                          n_candidates=int(c.usable.sum()), body=body)
    return dataclasses.replace(everything.subset(config.sim.max_combinations, config.sim.seed),
                               timings_s={"plan": time.perf_counter() - t0})


def given(path: str, config: Config, placements, grasp_ids=None) -> Prepared:
    """The whole file as the part of given placements (:func:`whole_part`; placements as
    :func:`prepare` takes them), numbered ``grasp_ids`` (None: by their place), the seeded
    subset of them; no convex pieces yet (:func:`make_ready`)."""
    t0 = time.perf_counter()
    whole = whole_part(path, config)
    prep = Prepared(path=path, sha256=whole.file_sha256, part=body_part(whole, config),
                    poses=poses_from_placements(placements), n_valid=len(placements[0]),
                    grasp_ids=None if grasp_ids is None else np.asarray(grasp_ids, np.int64))
    return dataclasses.replace(prep.subset(config.sim.max_combinations, config.sim.seed),
                               timings_s={"plan": time.perf_counter() - t0})


def validate(prepared: Prepared, config: Config, cache_dir=None, progress=None):
    """Lift every grasp of ``prepared`` (``physics.validate.validate_grasps``). Returns a
    ``Validation``. ``progress``: told of the compile and the grasps decided."""
    v = validate_grasps(prepared.part, prepared.poses, config, cache_dir, prepared.pieces,
                        progress=progress)
    if prepared.pieces is not None:
        v.decomposition_cached = prepared.decomposition_cached
    return v


@dataclass(frozen=True)
class TrialRound:
    """One round of the ranking's race: ``rows`` of the ranked grasps lifted in trials
    ``first .. first + count - 1``, all in one validation.

    Attributes
    ----------
    rows : (r,) int
        Rows of ``Ranking.scores`` (the ranked grasps) that ran this round.
    first, count : int
        Its trials.
    validation : physics.validate.Validation
        Its r * count worlds, grasp-major: world ``i * count + j`` is trial ``first + j`` of
        row ``rows[i]``.
    wall_s : float
        Seconds the round took.
    """

    rows: np.ndarray
    first: int
    count: int
    validation: object
    wall_s: float


@dataclass
class Ranking:
    """The trials of the ranked grasps and their scores.

    Attributes
    ----------
    scores : physics.ranking.GraspScores
        Per ranked grasp (``scores.grasp``: its index among the validated grasps,
        ``scores.ids``: its number), with the ranking ``scores.order``.
    trials : int
        Trials of the first round (``--trials``).
    rounds : list of TrialRound
        The race's rounds, in order (empty when there was no grasp to rank).
    outcome : str
        How the race ended (``physics.race.OUTCOMES``).
    robust_p_lower : float
        The robust level it raced for.
    wall_s : float
        Seconds the trials took (drawing, lifting and scoring).
    """

    scores: object
    trials: int
    rounds: list
    outcome: str
    robust_p_lower: float
    wall_s: float

    @property
    def validation(self):
        """The first round's validation (every ranked grasp's first ``trials`` trials), or
        None when there was no grasp to rank."""
        return self.rounds[0].validation if self.rounds else None

    @property
    def n_lifts(self) -> int:
        """Trial lifts of every round."""
        return int(sum(len(r.rows) * r.count for r in self.rounds))


def rank(prepared: Prepared, nominal, config: Config, cache_dir=None, every: bool = False,
         progress=None) -> Ranking | None:
    """Race the grasps to rank through perturbed trials and score them (``physics/race.py``).

    The grasps to rank: with ``every``, all of ``prepared``'s (``validate``, failing ones
    included); else its nominal successes, at most ``--rank-top`` of them, largest nominal
    margin first. Each round lifts its grasps' new trials in one validation (one world per
    trial); trial ``k`` draws the same errors for every grasp.

    Parameters
    ----------
    prepared : Prepared
    nominal : physics.validate.Validation
        The nominal validation of ``prepared``'s grasps.
    config : Config
    progress : callable(ProgressEvent), optional
        Told of each round's trials ('trials' events, labelled with the round).

    Returns None when the ranking is off (``--trials 0``).
    """
    tp, sim = config.trials, config.sim
    if tp.trials == 0:
        return None
    t0 = time.perf_counter()
    fall_m, tilt = sim.fall_threshold_mm * 1e-3, np.radians(sim.tilt_threshold_deg)
    r = nominal.result
    grasps = (np.arange(len(r.code)) if every else
              ranking.nominal_candidates(r.code, r.max_tilt_rad, r.max_slip_m, fall_m, tilt,
                                         tp.rank_top))
    rnd = race.first_round(len(grasps), tp.trials, tp.trial_budget)
    grasps = grasps[rnd.rows]
    ids = prepared.ids[grasps]
    # (grasp, trial) outcomes, a column per trial, widened as the rounds need
    code = np.zeros((len(grasps), tp.trials), np.int32)
    tilt_rad, slip_m = np.zeros(code.shape), np.zeros(code.shape)
    ran = np.zeros(code.shape, bool)
    rounds, used, outcome = [], 0, race.NOTHING
    scores = ranking.score_trials(grasps, code, tilt_rad, slip_m, fall_m, tilt, ran, ids)
    while rnd is not None and len(rnd.rows):
        t1 = time.perf_counter()
        v = _trial_round(prepared, nominal, config, cache_dir, grasps[rnd.rows], rnd,
                         progress, len(rounds) + 1)
        cols = slice(rnd.first, rnd.first + rnd.count)
        wider = ((0, 0), (0, max(0, cols.stop - code.shape[1])))
        code, tilt_rad, slip_m, ran = (np.pad(a, wider) for a in (code, tilt_rad, slip_m, ran))
        for name, out in (("code", code), ("max_tilt_rad", tilt_rad), ("max_slip_m", slip_m)):
            out[rnd.rows, cols] = getattr(v.result, name).reshape(len(rnd.rows), rnd.count)
        ran[rnd.rows, cols] = True
        used += len(rnd.rows) * rnd.count
        rounds.append(TrialRound(rows=rnd.rows, first=rnd.first, count=rnd.count,
                                 validation=v, wall_s=time.perf_counter() - t1))
        scores = ranking.score_trials(grasps, code, tilt_rad, slip_m, fall_m, tilt, ran, ids)
        rnd, outcome, _ = race.next_round(scores, rnd.rows, rnd.first + rnd.count, used, tp)
    return Ranking(scores=scores, trials=tp.trials, rounds=rounds, outcome=outcome,
                   robust_p_lower=tp.robust_p_lower, wall_s=time.perf_counter() - t0)


def _trial_round(prepared, nominal, config, cache_dir, grasps, rnd, progress, number: int):
    """Lift trials ``rnd.first ..`` of ``grasps`` (indices among the validated grasps) in one
    validation. Returns its Validation."""
    bounds = prepared.part.bounds_m
    draws = trials.draw_trials(config.trials, rnd.count, bounds[1] - bounds[0], rnd.first)
    centre = nominal.mjm.body_ipos[nominal.info.part_body][:2]
    poses = HookPoses(prepared.poses.xy_m[grasps], prepared.poses.yaw_rad[grasps])
    var = trials.trial_variation(draws, len(grasps), config.scene.tip_gap_mm * 1e-3)
    return validate_grasps(prepared.part, trials.trial_poses(poses, draws, centre), config,
                           cache_dir, prepared.pieces, progress=progress, variation=var,
                           stage="trials", label=f"round {number}")
