"""Frozen parameter dataclasses, one per stage, composed into one :class:`Config`.

Every field carries its unit in its name, and its command-line option, help text and choices in
its metadata (:func:`option`): the CLI is generated from these classes, so a default, a help
text and the option an error message names all come from here. ``__post_init__`` rejects
absurd values with a :class:`~wiregrasp_batch.errors.ParamError` naming the option.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field

from wiregrasp_batch.errors import ParamError

UNITS = ("auto", "mm", "m", "in")
ORIENTATIONS = ("as-is", "flat")
DILATIONS = ("exact", "iterative")
BODIES = ("split", "merged")
BEDS = ("powder", "plate")

TIP_REACH_MM = 3.0
"""How far the default bent tip reaches under the part beyond the offset contour, mm: the
default tip length is the outline offset + this (4.5 mm at the defaults)."""


BACKENDS = ("auto", "cuda", "cpu", "mujoco")


def option(default, help: str, *, flag: str | None = None, choices=None,
           invert: str | None = None, validate: bool = True, from_grasps: bool = False):
    """A dataclass field with its command-line option.

    Parameters
    ----------
    default
        The default value (immutable).
    help : str
        Help text (the default is appended by the CLI).
    flag : str, optional
        The option's name; default ``--`` + the field name with dashes.
    choices : tuple, optional
        Allowed values.
    invert : str, optional
        For a bool field that defaults to True: the flag that sets it False (e.g.
        ``--keep-failed`` for ``retire_failed``).
    validate : bool
        Whether ``validate`` (given placements, no planning) offers the option too.
    from_grasps : bool
        ``validate`` takes the value from the grasp file's placement unless the option is
        given (and then refuses a file made otherwise).
    """
    return field(default=default, metadata={"help": help, "flag": flag, "choices": choices,
                                            "invert": invert, "validate": validate,
                                            "from_grasps": from_grasps})


def flag_of(cls, name: str) -> str:
    """The command-line option of field ``name`` of a parameter dataclass."""
    f = cls.__dataclass_fields__[name]
    md = f.metadata
    return md.get("invert") or md.get("flag") or "--" + name.replace("_", "-")


def _check(obj, name: str, cond: bool, msg: str) -> None:
    if not cond:
        raise ParamError(f"{flag_of(type(obj), name)} {msg}")


def check_range(flag: str, value, lo, hi) -> None:
    """ParamError ``<flag> must be between <lo> and <hi>, got <value>`` unless ``lo <= value <=
    hi`` (None is out of range): the check of every numeric option."""
    if value is None or not lo <= value <= hi:
        raise ParamError(f"{flag} must be between {lo} and {hi}, got {value}")


def _between(obj, name: str, lo, hi) -> None:
    check_range(flag_of(type(obj), name), getattr(obj, name), lo, hi)


def _one_of(obj, name: str) -> None:
    choices = type(obj).__dataclass_fields__[name].metadata["choices"]
    _check(obj, name, getattr(obj, name) in choices, f"must be one of {', '.join(choices)}")


@dataclass(frozen=True)
class PlanParams:
    """Parameters of the planning stage (paper section III.A-F, Table I).

    Attributes
    ----------
    units : str
        Unit of the STL coordinates: 'auto' (decided from the extents), 'mm', 'm' or 'in'.
    orientation : str
        'as-is' (as printed) or 'flat' (resting on the largest stable face of the hull).
    bitmap_size_px : int
        Width and height W = H of the square silhouette bitmap, pixels.
    pixels_per_mm : float or None
        Bitmap scale s; None chooses it so the part plus offset fills ~80 % of the bitmap.
    wire_diameter_mm : float
        Diameter of the gripper wires, mm (the outline offset and the simulated wires).
    clearance_mm : float
        Gap between the wire surface and the part outline, mm. Offset = radius + clearance.
    dilation : str
        'exact' Euclidean offset (distance transform) or 'iterative' repeated 3x3 dilation.
    n_target : int
        The contour is resampled to exactly ``n_target + 1`` points.
    convex_angle_deg : float
        Turning-angle threshold of equations 8-9, degrees.
    min_interval : int
        Minimum cyclic index gap between two points of a quadruple.
    distance_factor : float
        Polygon-centroid distance threshold as a fraction of the part's XY bounding-box diagonal.
    bodies : str
        'split': every disconnected body of the file is a part of its own (planned and
        validated alone); 'merged': the whole file is one part. A file of one body is one part
        either way.
    fuse_gap_mm : float
        Shells of a file whose surfaces cross or come closer than this are one body (with
        ``bodies`` 'split'), mm. A binder-jet printer lays powder 35-100 um thick and its binder
        wicks about as far past a printed surface, so shells this close are bound into one part
        in print, while parts on a build plate stand millimetres apart; CAD shells that touch
        are exported 0 to a few um apart.
    feature_scale_mm : float or None
        Outline features (teeth, notches, bumps) narrower than this are ignored when the
        points are classified, mm: a point convex only because of such a feature is not convex
        (``contour.classify_at_scale``). None: the default bent tip's length, offset +
        ``TIP_REACH_MM`` (4.5 mm at the defaults), the span the tip bridges. 0: the paper's
        classification exactly.
    max_triangles : int
        The cap on a part's planning memory, in triangles of one shell: a file whose estimate
        (``planning.budget``: about 1 kB a triangle and 4 kB a shell) exceeds what this many
        would take is refused before the work. The default, 2 GB or so, leaves room for a
        sweep's workers on a 16 GB machine.
    max_quadruples : int
        Most valid quadruples a plan keeps; beyond, a reproducible uniform sample of this many
        (``quadruples.find_quadruples``). Each kept one costs about 200 bytes at the plan's peak
        memory and 23 bytes of plan.json (docs/performance.md, "Planning memory"): the default
        bounds a plan near 200 MB over its base, where an unbounded ``--n-target 400`` needed
        gigabytes.
    """

    units: str = option("auto", "unit of the STL coordinates (auto: decided from the extents, "
                                "and printed; refused where two units are plausible)",
                        choices=UNITS, from_grasps=True)
    orientation: str = option("as-is", "as printed, or resting flat on its largest stable "
                                       "hull face", choices=ORIENTATIONS, from_grasps=True)
    bitmap_size_px: int = option(2500, "silhouette bitmap width = height, px",
                                 flag="--bitmap-size", validate=False)
    pixels_per_mm: float | None = option(None, "bitmap scale, px/mm (default: the part plus "
                                               "offset fills ~80%% of the bitmap)",
                                         validate=False)
    wire_diameter_mm: float = option(0.8, "gripper wire diameter, mm")
    clearance_mm: float = option(1.1, "gap between wire surface and part, mm; outline offset "
                                      "= wire radius + clearance")
    dilation: str = option("exact", "exact Euclidean offset, or the paper's repeated 3x3 "
                                    "dilation", choices=DILATIONS, validate=False)
    n_target: int = option(80, "the contour is resampled to n+1 evenly spaced points",
                           validate=False)
    convex_angle_deg: float = option(10.0, "turning-angle threshold between flat and "
                                           "concave/convex, degrees", validate=False)
    min_interval: int = option(2, "smallest cyclic index gap between two points of a "
                                  "quadruple", validate=False)
    distance_factor: float = option(0.03, "largest polygon-centroid distance, as a fraction "
                                          "of the XY bounding-box diagonal", validate=False)
    bodies: str = option("split", "split: every disconnected body of the file is a part of "
                                  "its own, with its own outputs; merged: the whole file is one "
                                  "part", choices=BODIES, validate=False)
    fuse_gap_mm: float = option(0.1, "shells whose surfaces cross or come closer than this "
                                     "are one part (they fuse when printed), mm",
                                validate=False)
    feature_scale_mm: float | None = option(None, "outline features (teeth, notches) narrower "
                                                  "than this are ignored when classifying "
                                                  "points, mm (default: the bent tip's length, "
                                                  "offset + 3 mm; 0: the paper's rule)",
                                            validate=False)
    max_triangles: int = option(2_000_000, "the cap on a part's planning memory, as the "
                                           "triangles of one shell (about 1 kB each, a shell "
                                           "4 kB): a file over it is refused before the work")
    max_quadruples: int = option(1_000_000, "most valid quadruples kept (beyond: a reproducible "
                                            "random sample of this many; each costs ~200 B of "
                                            "memory)", validate=False)

    def __post_init__(self):
        for name in ("units", "orientation", "dilation", "bodies"):
            _one_of(self, name)
        _between(self, "bitmap_size_px", 64, 20000)
        if self.pixels_per_mm is not None:
            _between(self, "pixels_per_mm", 0.01, 1000)
        _between(self, "wire_diameter_mm", 0.05, 20.0)
        _between(self, "clearance_mm", 0.0, 50.0)
        _between(self, "n_target", 7, 2000)
        _between(self, "convex_angle_deg", 0.0, 90.0)
        _between(self, "min_interval", 1, (self.n_target + 1) // 4)
        _check(self, "distance_factor", 0.0 < self.distance_factor <= 1.0,
               f"must be in (0, 1], got {self.distance_factor}")
        _between(self, "fuse_gap_mm", 0.0, 10.0)
        if self.feature_scale_mm is not None:
            _between(self, "feature_scale_mm", 0.0, 1000.0)
        _between(self, "max_quadruples", 1, 1 << 28)
        _between(self, "max_triangles", 1, 20_000_000)

    @property
    def feature_scale_m(self) -> float:
        """Length below which outline features are ignored when classifying, m (0: never)."""
        if self.feature_scale_mm is None:
            return self.offset_m + TIP_REACH_MM * 1e-3
        return self.feature_scale_mm * 1e-3

    @property
    def wire_radius_m(self) -> float:
        """Radius of the gripper wires, m."""
        return 0.5e-3 * self.wire_diameter_mm

    @property
    def offset_m(self) -> float:
        """Outward offset of the outline: wire radius + clearance, metres."""
        return (0.5 * self.wire_diameter_mm + self.clearance_mm) * 1e-3


@dataclass(frozen=True)
class SceneParams:
    """Parameters of the physics scene (the wire itself is ``PlanParams.wire_diameter_mm``).

    Attributes
    ----------
    coacd_threshold : float
        CoACD concavity threshold (smaller: more pieces).
    max_hull_vertices : int
        Cap on the vertices of each convex piece.
    max_pieces : int
        Cap on the number of convex pieces (CoACD merges beyond it).
    density_kg_m3 : float
        Part density, kg/m^3 (green binder-jet steel ~4500).
    friction : float
        Sliding friction coefficient of part, wires and bed (steel wire on a green binder-jet
        part: rough, powder-coated; 0.8 is a middle value, the tips carry the part from below so
        verdicts depend little on it).
    tip_length_mm : float or None
        Length of the bent tip, mm; None: long enough to reach under the part from the offset
        contour (offset + 3 mm).
    tip_gap_mm : float
        Vertical gap between the top of the tip and the part's lowest point at the start, mm.
    wire_length_mm : float
        Length of the vertical wire segment, mm.
    hull_tolerance_mm : float
        Each convex piece's faces coplanar to within this are merged before it becomes a
        collision mesh, mm (``decompose.merge_coplanar``): CoACD's hulls carry near-duplicate
        vertices on their faces and edges, between which MuJoCo C's plane-mesh collision
        switches the contacts of a face resting on the bed, rocking the part. 0: the pieces as
        they are. 0.01 mm is 1/80 of the wire's thickness.
    collider_tolerance_mm : float
        How far the convex pieces may bulge past the part's true surface near a hook (within 2
        mm of its wire or tip), mm; beyond it, or where a wire or tip starts inside a piece,
        the pieces are refined there (``physics.colliders``). 0.1 mm is 1/8 of the wire's
        thickness and a third of a trial's hook error.
    bed_tolerance_mm : float
        Where the part meets the bed, its convex pieces must meet it to within this, mm; else
        they are corrected (the part's resting vertices added to the nearest pieces). 0.05 mm
        is the contact gap: a part resting on its pieces then rests as on its true face.
    refine_pieces : int
        Most convex pieces the refinement at the hooks may add (0: the pieces are checked,
        not refined).
    refine_s : float
        Most seconds the refinement may take per part (a refinement stopped by it is not
        cached).
    contact_gap_mm : float
        Contacts of the part with the bed and the wires are looked for this far apart (MuJoCo's
        geom ``gap``: found, but acting only once the surfaces touch), mm. Found only once
        touching (0), a contact a few nanometres deep is lost and found again from step to
        step: MuJoCo C's plane-mesh collision switches between near-equal vertices of a face
        resting on the bed and drops the far end, and the capsule-mesh narrow phase loses
        shallow tip contacts, so resting and carried parts rocked on their contacts (a cycle of
        a few steps, kicks of 0.06-0.3 rad/s). 0.05 mm, 1/16 of the wire's thickness, keeps
        every contact of the shipped parts steady at rest and while carried (docs/performance.md,
        "Contacts"); contacts that do not touch cost contact slots, not constraint rows.
    bed : str
        What the part rests in before the hooks take it. 'powder' (the printer's build box, the
        paper's setting): the loose powder around the part holds it in its printed pose,
        neither tipping nor sliding (its orientation and its position in the plane pinned, its
        height free, resting on the bed below), until the tips carry ``SimParams.pickup_share``
        of its weight; then it is released and free. 'plate': the part lies bare on a plate or
        tray and rests in whatever pose it settles to (``--orientation flat`` puts it on its
        largest stable face); a part that still moves while settling gets a note.
    """

    coacd_threshold: float = option(0.05, "CoACD concavity threshold (smaller: more pieces)")
    max_hull_vertices: int = option(64, "most vertices of one convex piece")
    max_pieces: int = option(32, "most convex pieces (CoACD merges beyond it)")
    density_kg_m3: float = option(4500.0, "part density, kg/m^3 (green binder-jet steel)")
    friction: float = option(0.8, "sliding friction of part, wires and bed")
    tip_length_mm: float | None = option(None, "bent tip length, mm (default: offset + 3 mm, "
                                               "reaching 3 mm under the part)")
    tip_gap_mm: float = option(0.5, "gap between the tip's top and the part's bottom at the "
                                    "start, mm")
    wire_length_mm: float = option(40.0, "length of the vertical wire segment, mm")
    hull_tolerance_mm: float = option(0.01, "convex pieces: faces coplanar to within this "
                                            "are merged, mm (0: as decomposed)")
    contact_gap_mm: float = option(0.05, "contacts with bed and wires are looked for this "
                                         "far apart and act once touching, mm")
    bed: str = option("powder", "powder: the part is held in its printed pose until the tips "
                                "carry it (the printer's build box); plate: it rests bare on "
                                "a plate in the pose it settles to", choices=BEDS,
                      from_grasps=True)
    collider_tolerance_mm: float = option(0.1, "convex pieces may bulge this far past the part "
                                               "near a hook before they are refined there, mm")
    bed_tolerance_mm: float = option(0.05, "convex pieces meet the bed within this where the "
                                           "part does, else they are corrected, mm")
    refine_pieces: int = option(32, "most convex pieces added by refining them at the hooks "
                                    "(0: check only)")
    refine_s: float = option(120.0, "most seconds the refinement at the hooks takes per part")

    def __post_init__(self):
        _one_of(self, "bed")
        _check(self, "coacd_threshold", 0.01 <= self.coacd_threshold <= 1.0,
               f"must be between 0.01 and 1, got {self.coacd_threshold}")
        _between(self, "max_hull_vertices", 4, 256)
        _between(self, "max_pieces", 1, 512)
        _between(self, "density_kg_m3", 10.0, 30000.0)
        _between(self, "friction", 0.0, 5.0)
        if self.tip_length_mm is not None:
            _between(self, "tip_length_mm", 0.1, 200.0)
        _between(self, "tip_gap_mm", 0.0, 20.0)
        _between(self, "wire_length_mm", 1.0, 2000.0)
        _between(self, "contact_gap_mm", 0.0, 5.0)
        _between(self, "hull_tolerance_mm", 0.0, 1.0)
        _between(self, "collider_tolerance_mm", 0.001, 10.0)
        _between(self, "bed_tolerance_mm", 0.001, 10.0)
        _between(self, "refine_pieces", 0, 1024)
        _between(self, "refine_s", 0.0, 86400.0)


@dataclass(frozen=True)
class SimParams:
    """Parameters of the lift simulation and of the verdicts.

    Attributes
    ----------
    backend : str
        'auto', 'cuda', 'cpu' (mujoco_warp on Warp's CPU device) or 'mujoco' (MuJoCo C).
    timestep_s : float
        Physics timestep, s.
    settle_s : float
        Time the part rests before the hooks start rising, s.
    lift_speed_mm_s : float
        Hook rise speed, mm/s.
    lift_height_mm : float
        Total hook rise, mm; then the hooks hold.
    lift_ramp_s : float
        Time the hooks take to speed up from rest to the lift speed, and to brake from it to
        rest at the top, s: constant accelerations (1 m/s^2 at the defaults, a tenth of
        gravity, so a carried part stays seated on the tips), each over
        ``lift_speed x lift_ramp_s / 2`` of the rise (the two at most the whole rise). 0: they
        start and stop within one timestep.
    lift_s : float
        Simulated seconds in all (settle + rise + hold), s.
    fall_threshold_mm : float
        Drop of the part relative to the mean wire height after the pick-up that counts as a
        fall, mm.
    pickup_share : float
        Share of the part's weight the tips must carry for it to count as picked up, while
        the bed's load on it has fallen to ``1 - pickup_share`` of the weight, for
        ``pickup_hold_s`` in a row. Falls are measured from there; in
        powder the part is released there.
    pickup_hold_s : float
        How long the bed's load must stay that low, s: a kick of a step or two (a wire
        touching a piece as the hooks start) is not a pick-up. 2 ms: the contacts' time
        constant; the tips rise 0.2 mm meanwhile, carrying the part.
    tilt_threshold_deg : float
        Rotation from the initial orientation that counts as a tilt, degrees.
    max_speed_m_s : float
        Any body speed above this marks the world unstable (runaway), m/s.
    marginal_tilt_deg, marginal_slip_mm : float
        A success whose largest tilt came within this of the tilt threshold (degrees), or
        whose largest drop since the pick-up within this of the fall threshold (mm), is
        marginal (``physics/marginal.py``).
    marginal_spin_deg_s, marginal_drop_mm_s : float
        A tilt that crossed its threshold turning slower than this (degrees/s), a fall after
        the pick-up that crossed it sliding down slower than this relative to the wires
        (mm/s), is marginal.
    max_worlds : int
        Most worlds stepped at once, before the memory budget: the Warp pool's size (the
        grasps stream through it), MuJoCo C's batch.
    max_combinations : int or None
        Validate a reproducible random subset of this many combinations (None: all).
    seed : int
        Seed of that subset.
    solref_timeconst_s, solref_dampratio : float
        Contact stiffness and damping (MuJoCo solref). Damping ratio 1, critically damped: a
        green binder-jet part set down on the bed or picked up by steel wire does not bounce.
        At 0.3 (a restitution of about 0.37) parts bounced off the tips at pick-up and the
        carried and resting contacts switched on and off every few steps, walking the part and
        pumping energy into it (docs/performance.md, "Contacts").
    impratio : float
        Ratio of the friction rows' impedance to the normal rows' (MuJoCo impratio, elliptic
        cone). 10: friction holds a part that static friction holds; at 1 (MuJoCo's default,
        soft friction) a part resting on the bed or on tilted tips crept sideways, 15 um in a
        second on the bed for a part resting tilted on an edge, against 1.5 um at 10.
    solver_iterations, ls_iterations : int
        Newton solver and line-search iterations at most per step. 8: on a GPU the solver
        loop runs until the batch's slowest world converges, and the cap ran 1.18x faster than
        20 on an H100 at 16384 worlds; on MuJoCo C (200 grasps x 10 s each of
        octagonal_pocket, diff_carrier, plate_holes) it flipped none of 452 success verdicts
        against 20 (docs/performance.md).
    nconmax, njmax : int or None
        Contact and constraint buffers per world; None sizes them from the scene (and an
        overflow reruns the batch with doubled buffers).
    retire_failed : bool
        Park the part of a world as soon as its grasp has failed, so that it costs the batch
        nothing more. Verdicts are frozen at the failure either way; False simulates every
        world to the end (to time the raw physics).
    deterministic : bool
        mujoco_warp's deterministic mode on the Warp backends: a rerun on a GPU gives the same
        bits (by default the GPU's contact order varies run to run). Warp CPU and MuJoCo C are
        deterministic either way.
    cpu_tail_worlds : int
        With ``backend='auto'`` on a GPU: once the pool's queue is empty and at most this many
        grasps are still running, they finish on MuJoCo C on all cores (a GPU step costs about
        as much for 300 worlds as for 3, a CPU's falls with them). 0: the GPU does everything.
        256 beat 1024 end to end on an H100 host (3000 angle_block grasps: 12.0 s against
        13.9 s, batch by batch before the pool).
    gpu_min_worlds : int or None
        With ``backend='auto'`` on a GPU: at most this many combinations run on MuJoCo C from
        the start (None: 64 per core, the crossover measured on a 16-core H100 host, see
        ``backends.starts_on_cpu``).
    early_success : bool
        Decide a grasp a success as soon as it is proven steady (``physics/verdicts.py``: picked
        up, then steady over a window by the four tolerances below, and the window's drift
        extrapolated over the rest of the lift reaches no threshold); its world stops there,
        and its max tilt and slip are those up to the decision. False (``--full-lift``):
        every grasp that does not fail is simulated for the whole lift.
    steady_window_s : float
        Length of that window, s.
    steady_drift_mm, steady_rotation_deg : float
        Largest change over the window of the part's height relative to the wires (mm) and of
        its orientation (degrees).
    steady_speed_mm_s, steady_spin_deg_s : float
        Largest speed relative to the hooks (mm/s) and angular speed (degrees/s) at any step of
        the window.
    settle_once : bool
        Settle the part in one world and start every world from that state
        (``physics/settle.py``; every world settles on its own if the part moved more than
        half the tip gap while settling). False (``--settle-each-world``): every world
        settles on its own.
    """

    backend: str = option("auto", "auto: CUDA if present, else MuJoCo C on all cores; cuda; "
                                  "cpu: mujoco_warp on Warp's CPU device; mujoco: MuJoCo C",
                          choices=BACKENDS)
    timestep_s: float = option(0.0005, "physics timestep, s")
    settle_s: float = option(0.1, "rest before the hooks start rising, s")
    lift_speed_mm_s: float = option(100.0, "hook rise speed, mm/s")
    lift_height_mm: float = option(800.0, "total hook rise, mm; then the hooks hold")
    lift_ramp_s: float = option(0.1, "time the hooks take to speed up to the lift speed and to "
                                     "brake from it to rest at the top, s (constant "
                                     "accelerations; 0: within one timestep)")
    lift_s: float = option(10.0, "simulated seconds in all (settle + rise + hold)")
    fall_threshold_mm: float = option(5.0, "drop of the part relative to the wires, once they "
                                           "carry it, that counts as a fall, mm")
    pickup_share: float = option(0.9, "share of the part's weight the tips must carry for it "
                                      "to count as picked up (in powder: released)")
    pickup_hold_s: float = option(0.002, "how long the tips must carry that share for the "
                                         "part to count as picked up, s")
    tilt_threshold_deg: float = option(10.0, "rotation from the settled orientation that "
                                             "counts as a tilt, degrees")
    max_speed_m_s: float = option(20.0, "a part faster than this is unstable (runaway), m/s")
    marginal_tilt_deg: float = option(2.0, "a success whose tilt came this near the tilt "
                                           "threshold is marginal, degrees")
    marginal_slip_mm: float = option(1.0, "a success whose drop came this near the fall "
                                          "threshold is marginal, mm")
    marginal_spin_deg_s: float = option(10.0, "a tilt that crossed its threshold turning slower "
                                              "than this is marginal, degrees/s")
    marginal_drop_mm_s: float = option(10.0, "a fall that crossed its threshold sliding slower "
                                             "than this is marginal, mm/s")
    max_worlds: int = option(16384, "most worlds stepped at once (the Warp pool's size)")
    max_combinations: int | None = option(None, "validate a reproducible random subset of "
                                                "this many quadruples (default: all)")
    seed: int = option(0, "seed of that subset")
    solref_timeconst_s: float = option(0.002, "contact time constant (MuJoCo solref), s")
    solref_dampratio: float = option(1.0, "contact damping ratio (MuJoCo solref; 1: "
                                          "critically damped, no bounce)")
    impratio: float = option(10.0, "friction-to-normal impedance ratio (MuJoCo impratio; "
                                   "larger: friction creeps less)")
    solver_iterations: int = option(8, "Newton iterations per step at most")
    ls_iterations: int = option(50, "line-search iterations per Newton iteration at most")
    nconmax: int | None = option(None, "contacts per world (default: sized from the scene)")
    njmax: int | None = option(None, "constraint rows per world (default: sized from the "
                                     "scene)")
    retire_failed: bool = option(True, "simulate failed grasps to the end (default: park them "
                                       "at the failure; same verdicts, less work)",
                                 invert="--keep-failed")
    deterministic: bool = option(False, "GPU runs repeat bit for bit (mujoco_warp's "
                                        "deterministic mode; slower)")
    cpu_tail_worlds: int = option(256, "auto on a GPU: the pool's last N running grasps "
                                       "finish on MuJoCo C (0: never)")
    gpu_min_worlds: int | None = option(None, "auto on a GPU: at most N quadruples run on "
                                              "MuJoCo C from the start (default: 64 per core)")
    early_success: bool = option(True, "simulate every grasp for the whole lift (default: a "
                                       "grasp proven steady is decided a success there)",
                                 invert="--full-lift")
    steady_window_s: float = option(0.25, "early success: a picked-up part must stay steady "
                                          "over this window, s")
    steady_drift_mm: float = option(0.01, "early success: largest change of the part's height "
                                          "relative to the wires over the window, mm")
    steady_rotation_deg: float = option(0.01, "early success: largest rotation over the "
                                              "window, degrees")
    steady_speed_mm_s: float = option(10.0, "early success: largest speed relative to the "
                                           "hooks in the window, mm/s")
    steady_spin_deg_s: float = option(1.0, "early success: largest angular speed in the "
                                           "window, degrees/s")
    settle_once: bool = option(True, "every world settles on its own (default: one world "
                                     "settles, every world starts from its state)",
                               invert="--settle-each-world")

    def __post_init__(self):
        _one_of(self, "backend")
        _between(self, "timestep_s", 1e-5, 0.02)
        _between(self, "settle_s", 0.0, 10.0)
        _between(self, "lift_speed_mm_s", 0.1, 10000.0)
        _between(self, "lift_height_mm", 0.1, 10000.0)
        _between(self, "lift_ramp_s", 0.0, 100.0)
        _between(self, "lift_s", 0.01, 1000.0)
        _check(self, "lift_s", self.lift_s > self.settle_s,
               f"must be longer than {flag_of(SimParams, 'settle_s')}")
        _between(self, "fall_threshold_mm", 0.01, 1000.0)
        _between(self, "pickup_share", 0.01, 1.0)
        _between(self, "pickup_hold_s", 0.0, 1.0)
        _between(self, "tilt_threshold_deg", 0.01, 180.0)
        _between(self, "max_speed_m_s", 0.01, 1e4)
        _between(self, "marginal_tilt_deg", 0.0, self.tilt_threshold_deg)
        _between(self, "marginal_slip_mm", 0.0, self.fall_threshold_mm)
        _between(self, "marginal_spin_deg_s", 0.0, 1e5)
        _between(self, "marginal_drop_mm_s", 0.0, 1e5)
        _between(self, "max_worlds", 1, 1 << 22)
        _between(self, "cpu_tail_worlds", 0, 1 << 22)
        if self.gpu_min_worlds is not None:
            _between(self, "gpu_min_worlds", 0, 1 << 22)
        if self.max_combinations is not None:
            _between(self, "max_combinations", 1, 1 << 31)
        _between(self, "seed", 0, (1 << 32) - 1)
        for name in ("nconmax", "njmax"):
            if getattr(self, name) is not None:
                _between(self, name, 1, 1 << 20)
        _between(self, "solref_timeconst_s", 2e-5, 1.0)
        _check(self, "timestep_s", self.solref_timeconst_s >= 2 * self.timestep_s,
               f"must be at most half the contact time constant ({self.solref_timeconst_s} s)")
        _between(self, "solref_dampratio", 0.05, 2.0)
        _between(self, "impratio", 0.1, 1000.0)
        _between(self, "solver_iterations", 1, 1000)
        _between(self, "ls_iterations", 1, 1000)
        _between(self, "steady_window_s", 0.001, 100.0)
        _check(self, "steady_window_s", self.steady_window_s >= 2 * self.timestep_s,
               f"must be at least two timesteps ({2 * self.timestep_s} s)")
        _between(self, "steady_drift_mm", 0.0, 100.0)
        _between(self, "steady_rotation_deg", 0.0, 90.0)
        _between(self, "steady_speed_mm_s", 0.0, 1e4)
        _between(self, "steady_spin_deg_s", 0.0, 1e5)

    @property
    def nstep(self) -> int:
        """Number of physics steps of one lift."""
        return max(1, int(round(self.lift_s / self.timestep_s)))

    @property
    def pickup_steps(self) -> int:
        """Steps in a row the tips must carry the part for its pick-up (at least one)."""
        return max(1, int(round(self.pickup_hold_s / self.timestep_s)))

    @property
    def steady_steps(self) -> int:
        """Steps of the early success rule's window (0: the rule is off)."""
        if not self.early_success:
            return 0
        return max(2, int(round(self.steady_window_s / self.timestep_s)))


@dataclass(frozen=True)
class TrialParams:
    """The ranking: perturbed trials of the grasps and the error ranges they draw from.

    Each trial lifts a grasp once more under errors a real cell has; a grasp's success
    probability is its share of successful trials. Trial ``k`` draws the same errors for every
    grasp (common random numbers, seeded by ``trial_seed`` and ``k``), so grasps are compared
    under the same conditions, and a grasp's trials do not depend on which others are ranked.
    With every range at zero (sigmas and spreads 0, the friction and tip-gap ranges a single
    value equal to ``--friction`` and ``--tip-gap-mm``) each trial is the nominal lift.

    The grasps are raced (``physics/race.py``): each starts with ``trials`` trials; after
    every round the grasps whose 95 % interval lies below the leader's are dropped and the
    others get more trials, until the leader is robust, none can be, or a limit is reached.

    Attributes
    ----------
    trials : int
        Trials per ranked grasp in the first round (with ``race`` off: the only round); 0 turns
        the ranking off. 8: a clean first round bounds the success probability at 0.68, and
        a grasp with 2 failures in 8 (upper bound 0.59) drops out.
    race : bool
        Give the survivors more trials until a robust grasp is found (see above). False
        (``--fixed-trials``): every ranked grasp gets ``trials`` trials, one round.
    robust_p_lower : float
        A grasp is robust when the 95 % lower bound of its success probability reaches this;
        the race stops when the leader's does. 0.9: at most one grasp in ten fails in the
        cell, at 95 % confidence; 35 trials, every one a success, reach it.
    max_trials : int
        Most trials one grasp gets in the race. 256: a grasp that succeeds 95 % of the time
        reaches 0.9 after about 75 trials; one that needs more is not robust in practice.
    trial_budget : int
        Most trial lifts of a ranking in all (rounds and grasps together, the first round
        included: beyond it, the first round takes fewer grasps). 16000: the lifts of the
        top 1000 grasps x 16 trials, the GPU's target batch (docs/performance.md).
    rank_top : int
        ``run``: rank at most this many nominal successes, those with the largest nominal
        margin (``validate`` ranks every given grasp).
    ranking_size : int
        Grasps listed in results.json's ``ranking``.
    trial_seed : int
        Seed of the trials' draws.
    The defaults are estimates of a cell's errors, not measurements of one:

    hook_error_mm : float
        Standard deviation of each hook's position error, per axis in the plane, mm. 0.3: a
        3-sigma error (0.9 mm) stays inside the 1.1 mm clearance the plan leaves between wire
        and part, the largest error the planned geometry is meant to absorb.
    tip_yaw_error_deg : float
        Standard deviation of each bent tip's direction error, degrees. 3: a tip bent in a
        simple jig points within about +-10 degrees (3 sigma); at the default 4.5 mm tip it
        moves the tip's end sideways by 0.24 mm per sigma.
    part_yaw_error_deg : float
        Standard deviation of the part's yaw in the bed, degrees, applied as a rotation of the
        four hooks about the part's centre of mass. 1: the part lies where the build put it,
        give or take depowdering; 1 degree moves a point 50 mm from the centre by 0.9 mm.
    tip_gap_min_mm, tip_gap_max_mm : float
        Each tip's start gap under the part is uniform in this range, mm (whatever
        ``--tip-gap-mm``, the nominal). 0.2-1.0: the nominal 0.5 mm with loose powder lying a
        few tenths of a mm uneven. The verdicts judge the drop against the nominal gap: a tip
        that starts lower shows its extra gap as drop, as the cell would see it.
    friction_min, friction_max : float
        Part-wire sliding friction, uniform in this range (whatever ``--friction``). 0.5-1.0:
        dry steel on steel is about 0.5-0.8, a binder-coated green surface is rougher; the
        part-bed friction stays ``--friction``.
    density_error : float
        The part's density is scaled by a factor uniform in 1 +- this (mass and inertia
        together). 0.15: green binder-jet parts are about 50-60 % dense, varying with powder
        packing and binder saturation.
    com_shift : float
        The centre of mass moves by a shift uniform in +- this fraction of the part's bounding
        box, per axis (uneven density; the inertia about it is kept). 0.02: a density gradient
        of a few per cent across the part, as powder packs denser at the bottom.
    """

    trials: int = option(8, "perturbed trials per ranked grasp in the race's first round "
                            "(0: no ranking)")
    race: bool = option(True, "every ranked grasp gets exactly --trials trials, in one round "
                              "(default: race them: more trials for the grasps still in the "
                              "lead until one is robust)", invert="--fixed-trials")
    robust_p_lower: float = option(0.9, "a grasp is robust when the 95 %% lower bound of its "
                                        "success probability reaches this; the race stops "
                                        "there")
    max_trials: int = option(256, "most trials one grasp gets in the race")
    trial_budget: int = option(16000, "most trial lifts of the ranking in all, every round "
                                      "and grasp")
    rank_top: int = option(1000, "run: rank at most N nominal successes, those with the "
                                 "largest nominal margin", validate=False)
    ranking_size: int = option(20, "grasps listed in results.json's ranking")
    trial_seed: int = option(0, "seed of the trials' draws")
    hook_error_mm: float = option(0.3, "hook position error per axis, standard "
                                       "deviation, mm")
    tip_yaw_error_deg: float = option(3.0, "bent-tip direction error, standard "
                                           "deviation, degrees")
    part_yaw_error_deg: float = option(1.0, "yaw of the part in the bed, standard "
                                            "deviation, degrees")
    tip_gap_min_mm: float = option(0.2, "least tip start gap under the part, mm")
    tip_gap_max_mm: float = option(1.0, "largest tip start gap under the part, mm")
    friction_min: float = option(0.5, "least part-wire friction")
    friction_max: float = option(1.0, "largest part-wire friction")
    density_error: float = option(0.15, "part density uniform in 1 +- this, as a "
                                        "fraction")
    com_shift: float = option(0.02, "centre-of-mass shift per axis, uniform in +- "
                                    "this fraction of the bounding box")

    def __post_init__(self):
        _between(self, "trials", 0, 4096)
        _between(self, "robust_p_lower", 0.01, 0.99)
        _between(self, "max_trials", max(self.trials, 1), 1 << 16)
        _between(self, "trial_budget", max(self.trials, 1), 1 << 31)
        _between(self, "rank_top", 1, 1 << 22)
        _between(self, "ranking_size", 0, 1 << 22)
        _between(self, "trial_seed", 0, (1 << 32) - 1)
        _between(self, "hook_error_mm", 0.0, 10.0)
        _between(self, "tip_yaw_error_deg", 0.0, 45.0)
        _between(self, "part_yaw_error_deg", 0.0, 45.0)
        _between(self, "tip_gap_min_mm", 0.0, 20.0)
        _between(self, "tip_gap_max_mm", self.tip_gap_min_mm, 20.0)
        _between(self, "friction_min", 0.0, 5.0)
        _between(self, "friction_max", self.friction_min, 5.0)
        _between(self, "density_error", 0.0, 0.9)
        _between(self, "com_shift", 0.0, 0.5)


# Bumped when the meaning of stored results changes, so that a sweep recomputes them.
# 2: a world is frozen at its first failure (metrics, penetration and overflow up to it).
# 3: the mujoco backend measures penetration (contact sensors); deep penetration -> unstable.
# 4: one row per body of a file; a part without a valid quadruple is done (0 combinations).
# 5: combinations carry their trials' success probability and rank.
# 6: early success (a grasp proven steady is decided then: metrics up to the decision), and
#    t_decided_s per combination.
# 7: hooks on driven slide joints (the contact solver sees their velocity), critically damped
#    contacts, impratio 10, a contact gap, merged hull faces; lean and yaw per combination;
#    bodies by contact (shells crossing or within --fuse-gap-mm are one part, crossing closed
#    shells joined), copies of a body moved from its first, refined samples on toothed rims;
#    the ranking races its grasps (trials per grasp differ), combinations carry their grasp
#    number (the plan's quadruple index) and their worst successful trial's tilt and slip.
# 8: the part rests in powder by default (held in its printed pose until the tips carry it;
#    --bed plate: bare), falls measured from the pick-up and "never picked up", the pick-up's
#    time and height, the failures' speeds and marginal verdicts per combination.
# 9: the pick-up measured against the part's weight (not the bed's load at the end of
#    settling); deep wire penetration unstable at once.
RESULTS_VERSION = 9


@dataclass(frozen=True)
class Config:
    """All parameters of one run; saved as JSON beside every result."""

    plan: PlanParams = field(default_factory=PlanParams)
    scene: SceneParams = field(default_factory=SceneParams)
    sim: SimParams = field(default_factory=SimParams)
    trials: TrialParams = field(default_factory=TrialParams)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def params_hash(self) -> str:
        """Hash of every parameter that changes a result (for sweep resume)."""
        d = self.to_dict()
        # These change speed or run-to-run bits, not what the results mean.
        same = ("backend", "max_worlds", "retire_failed", "deterministic", "cpu_tail_worlds",
                "gpu_min_worlds", "settle_once")
        d["sim"] = {k: v for k, v in d["sim"].items() if k not in same}
        d["trials"].pop("ranking_size")  # how many results.json lists, not what they are
        d["plan"].pop("max_triangles")  # which files are planned, not their results
        d["results_version"] = RESULTS_VERSION
        blob = json.dumps(d, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]
