"""Frozen parameter dataclasses, one per stage, composed into one :class:`Config`.

Every field carries its unit in its name; ``__post_init__`` rejects absurd values with a
:class:`~wiregrasp_batch.errors.ParamError` whose message names the CLI option.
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


def _check(cond, option, msg):
    if not cond:
        raise ParamError(f"{option} {msg}")


def _between(value, lo, hi, option):
    _check(lo <= value <= hi, option, f"must be between {lo} and {hi}, got {value}")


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
        Diameter of the gripper wires, mm.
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
    """

    units: str = "auto"
    orientation: str = "as-is"
    bitmap_size_px: int = 2500
    pixels_per_mm: float | None = None
    wire_diameter_mm: float = 0.8
    clearance_mm: float = 1.1
    dilation: str = "exact"
    n_target: int = 80
    convex_angle_deg: float = 10.0
    min_interval: int = 2
    distance_factor: float = 0.03

    def __post_init__(self):
        _check(self.units in UNITS, "--units", f"must be one of {', '.join(UNITS)}")
        _check(self.orientation in ORIENTATIONS, "--orientation",
               f"must be one of {', '.join(ORIENTATIONS)}")
        _check(self.dilation in DILATIONS, "--dilation", f"must be one of {', '.join(DILATIONS)}")
        _between(self.bitmap_size_px, 64, 20000, "--bitmap-size")
        if self.pixels_per_mm is not None:
            _check(0.01 <= self.pixels_per_mm <= 1000, "--pixels-per-mm",
                   f"must be between 0.01 and 1000, got {self.pixels_per_mm}")
        _between(self.wire_diameter_mm, 0.05, 20.0, "--wire-diameter-mm")
        _between(self.clearance_mm, 0.0, 50.0, "--clearance-mm")
        _between(self.n_target, 7, 2000, "--n-target")
        _between(self.convex_angle_deg, 0.0, 90.0, "--convex-angle-deg")
        _between(self.min_interval, 1, (self.n_target + 1) // 4, "--min-interval")
        _check(0.0 < self.distance_factor <= 1.0, "--distance-factor",
               f"must be in (0, 1], got {self.distance_factor}")

    @property
    def offset_m(self) -> float:
        """Outward offset of the outline: wire radius + clearance, metres."""
        return (0.5 * self.wire_diameter_mm + self.clearance_mm) * 1e-3


@dataclass(frozen=True)
class SceneParams:
    """Parameters of the physics scene (issue 3).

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
    wire_diameter_mm : float
        Wire diameter, mm.
    tip_length_mm : float or None
        Length of the bent tip, mm; None: long enough to reach under the part from the offset
        contour (offset + 3 mm).
    tip_gap_mm : float
        Vertical gap between the top of the tip and the part's lowest point at the start, mm.
    wire_length_mm : float
        Length of the vertical wire segment, mm.
    """

    coacd_threshold: float = 0.05
    max_hull_vertices: int = 64
    max_pieces: int = 32
    density_kg_m3: float = 4500.0
    friction: float = 0.8
    wire_diameter_mm: float = 0.8
    tip_length_mm: float | None = None
    tip_gap_mm: float = 0.5
    wire_length_mm: float = 40.0

    def __post_init__(self):
        _check(0.01 <= self.coacd_threshold <= 1.0, "--coacd-threshold",
               f"must be between 0.01 and 1, got {self.coacd_threshold}")
        _between(self.max_hull_vertices, 4, 256, "--max-hull-vertices")
        _between(self.max_pieces, 1, 512, "--max-pieces")
        _between(self.density_kg_m3, 10.0, 30000.0, "--density-kg-m3")
        _between(self.friction, 0.0, 5.0, "--friction")
        _between(self.wire_diameter_mm, 0.05, 20.0, "--wire-diameter-mm")
        if self.tip_length_mm is not None:
            _between(self.tip_length_mm, 0.1, 200.0, "--tip-length-mm")
        _between(self.tip_gap_mm, 0.0, 20.0, "--tip-gap-mm")
        _between(self.wire_length_mm, 1.0, 2000.0, "--wire-length-mm")


@dataclass(frozen=True)
class SimParams:
    """Parameters of the lift simulation and of the verdicts (issue 3).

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
    lift_s : float
        Simulated seconds in all (settle + rise + hold), s.
    fall_threshold_mm : float
        Slip of the part relative to the mean wire height that counts as a fall, mm.
    tilt_threshold_deg : float
        Rotation from the initial orientation that counts as a tilt, degrees.
    max_speed_m_s : float
        Any body speed above this marks the world unstable (runaway), m/s.
    max_worlds : int
        Most worlds stepped at once (chunks of the combinations), before the memory budget.
    max_combinations : int or None
        Validate a reproducible random subset of this many combinations (None: all).
    seed : int
        Seed of that subset.
    solref_timeconst_s, solref_dampratio : float
        Contact stiffness (MuJoCo solref). Kinematic hooks have no velocity in the contact
        equations, so a rising hook lags into the part by about 2 v timeconst dampratio^2:
        0.036 mm at 0.1 m/s with these defaults (measured), under 10 % of the wire diameter.
    solver_iterations, ls_iterations : int
        Newton solver and line-search iterations at most per step. 8 (was 20 until session
        6): on a GPU the solver loop runs until the batch's slowest world converges, and the
        cap ran 1.18x faster on an H100 at 16384 worlds; on MuJoCo C (200 grasps x 10 s each of
        octagonal_pocket, diff_carrier, plate_holes) it flipped none of 452 success verdicts,
        96-100 % of all verdicts were equal, and the successes' tilt and slip moved by medians
        under 0.005 degree / 0.001 mm (docs/PERF_NOTES.md, session 6).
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
        With ``backend='auto'`` on a GPU: once at most this many worlds of a batch are still
        undecided, they finish on MuJoCo C on all cores (a GPU step costs about as much for 300
        worlds as for 3, a CPU's falls with them), and a batch of at most this many
        combinations runs there from the start. 0: the GPU does everything. Default from the
        H100's measured rates: a 300-world step took 1.28 ms there, which 16 cores of MuJoCo C
        match at about 370 worlds; measured end to end in session 6, 256 beat 1024 (3000
        angle_block grasps: 12.0 s against 13.9 s).
    gpu_min_worlds : int or None
        With ``backend='auto'`` on a GPU: at most this many combinations run on MuJoCo C from
        the start (None: 64 per core, the crossover measured on a 16-core H100 host, see
        ``validate.starts_on_cpu``).
    """

    backend: str = "auto"
    timestep_s: float = 0.0005
    settle_s: float = 0.1
    lift_speed_mm_s: float = 100.0
    lift_height_mm: float = 800.0
    lift_s: float = 10.0
    fall_threshold_mm: float = 5.0
    tilt_threshold_deg: float = 10.0
    max_speed_m_s: float = 20.0
    max_worlds: int = 16384
    max_combinations: int | None = None
    seed: int = 0
    solref_timeconst_s: float = 0.002
    solref_dampratio: float = 0.3
    solver_iterations: int = 8
    ls_iterations: int = 50
    nconmax: int | None = None
    njmax: int | None = None
    retire_failed: bool = True
    deterministic: bool = False
    cpu_tail_worlds: int = 256
    gpu_min_worlds: int | None = None

    def __post_init__(self):
        _check(self.backend in ("auto", "cuda", "cpu", "mujoco"), "--backend",
               "must be one of auto, cuda, cpu, mujoco")
        _between(self.timestep_s, 1e-5, 0.02, "--timestep-s")
        _between(self.settle_s, 0.0, 10.0, "--settle-s")
        _between(self.lift_speed_mm_s, 0.1, 10000.0, "--lift-speed-mm-s")
        _between(self.lift_height_mm, 0.1, 10000.0, "--lift-height-mm")
        _between(self.lift_s, 0.01, 1000.0, "--lift-s")
        _check(self.lift_s > self.settle_s, "--lift-s", "must be longer than --settle-s")
        _between(self.fall_threshold_mm, 0.01, 1000.0, "--fall-threshold-mm")
        _between(self.tilt_threshold_deg, 0.01, 180.0, "--tilt-threshold-deg")
        _between(self.max_speed_m_s, 0.01, 1e4, "--max-speed-m-s")
        _between(self.max_worlds, 1, 1 << 22, "--max-worlds")
        _between(self.cpu_tail_worlds, 0, 1 << 22, "--cpu-tail-worlds")
        if self.gpu_min_worlds is not None:
            _between(self.gpu_min_worlds, 0, 1 << 22, "--gpu-min-worlds")
        if self.max_combinations is not None:
            _between(self.max_combinations, 1, 1 << 31, "--max-combinations")
        _check(self.solref_timeconst_s >= 2 * self.timestep_s, "--timestep-s",
               f"must be at most half the contact time constant ({self.solref_timeconst_s} s)")
        _between(self.solref_dampratio, 0.05, 2.0, "--solref-dampratio")
        _between(self.solver_iterations, 1, 1000, "--solver-iterations")
        _between(self.ls_iterations, 1, 1000, "--ls-iterations")

    @property
    def nstep(self) -> int:
        """Number of physics steps of one lift."""
        return max(1, int(round(self.lift_s / self.timestep_s)))


# Bumped when the meaning of stored results changes, so that a sweep recomputes them.
# 2: a world is frozen at its first failure (metrics, penetration and overflow up to it).
# 3: the mujoco backend measures penetration (contact sensors); deep penetration -> unstable.
RESULTS_VERSION = 3


@dataclass(frozen=True)
class Config:
    """All parameters of one run; saved as JSON beside every result."""

    plan: PlanParams = field(default_factory=PlanParams)
    scene: SceneParams = field(default_factory=SceneParams)
    sim: SimParams = field(default_factory=SimParams)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def params_hash(self) -> str:
        """Hash of every parameter that changes a result (for sweep resume)."""
        d = self.to_dict()
        # These change speed or run-to-run bits, not what the results mean.
        same = ("backend", "max_worlds", "retire_failed", "deterministic", "cpu_tail_worlds",
                "gpu_min_worlds")
        d["sim"] = {k: v for k, v in d["sim"].items() if k not in same}
        d["results_version"] = RESULTS_VERSION
        blob = json.dumps(d, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]
