"""Validation of grasps in physics: the part's scene, the chosen backend, the batched lift.

Returns one :class:`Validation` whatever the backend. Backend choice, batch sizing, overflow
reruns and the hand-over live in ``backends.py``. Reads and writes no files except through the
decomposition cache. The Warp backends' modules (warp, mujoco_warp, ``warp_batch``) are imported
where they run.
"""

from __future__ import annotations

import logging
import os
import platform
import time
from dataclasses import dataclass, field

from wiregrasp_batch.params import Config
from wiregrasp_batch.physics import backends
from wiregrasp_batch.physics.cache import decompose_part
from wiregrasp_batch.physics.drive import check_lift_is_judgeable
from wiregrasp_batch.physics.mujoco_c import run_mujoco
from wiregrasp_batch.physics.scene import build_scene
from wiregrasp_batch.physics.settle import broadcast
from wiregrasp_batch.physics.types import BatchResult, Lift
from wiregrasp_batch.planning.hooks import HookPoses
from wiregrasp_batch.progress import emit

log = logging.getLogger(__name__)


@dataclass
class Validation:
    """Outcome of validating k grasps.

    Attributes
    ----------
    result : BatchResult
        Per-grasp arrays, in input order.
    poses : HookPoses
        The grasps validated.
    backend, device : str
    mjm : mujoco.MjModel
    spec : mujoco.MjSpec
        The scene (for scene.xml).
    info : scene.SceneInfo
    timings_s : dict
    notes : list of str
        Reruns after overflow and other things a user should know.
    decomposition_cached : bool
        Whether the convex pieces came from the cache.
    """

    result: BatchResult
    poses: HookPoses
    backend: str
    device: str
    mjm: object
    spec: object
    info: object
    timings_s: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    decomposition_cached: bool = False


def build_part_scene(part, pieces, poses: HookPoses, config: Config):
    """The part's scene with its hooks at the first grasp (if any). Returns (MjModel,
    SceneInfo, MjSpec)."""
    first = len(poses.xy_m) > 0
    return build_scene(pieces, float(part.bounds_m[0, 2]), config.plan, config.scene, config.sim,
                       poses.xy_m[0] if first else None, poses.yaw_rad[0] if first else None)


class _Report:
    """Turns the backends' reports (grasps decided after so many steps of a batch) into the
    'compile' and ``stage`` events of ``wiregrasp_batch.progress``: 'validate' for grasps,
    'trials' for a ranking's trials. 'compile' is told only where something compiles (the
    Warp kernels' first step), never on MuJoCo C."""

    def __init__(self, progress, n: int, nstep: int, stage: str = "validate", label: str = ""):
        self.progress, self.n, self.nstep = progress, n, nstep
        self.stage, self.label = stage, label
        self.compiling = self.started = False

    def compile_start(self) -> None:
        self.compiling = True
        emit(self.progress, "compile", 0, 1)

    def start(self) -> None:
        """The stepping starts (the compile, if any, is over)."""
        if self.started:
            return
        self.started = True
        if self.compiling:
            emit(self.progress, "compile", 1, 1)
        emit(self.progress, self.stage, 0, self.n, fraction=0.0, label=self.label)

    def done(self) -> None:
        self.start()
        emit(self.progress, self.stage, self.n, self.n, fraction=1.0, label=self.label)

    def batch(self, first: int, size: int):
        """A ``(steps done, grasps decided)`` callback for the batch of ``size`` grasps from
        grasp ``first`` (earlier batches counted as decided); None without ``progress``."""
        if self.progress is None:
            return None

        def on_steps(steps: int, decided: int) -> None:
            self.start()
            done = max(decided, size * min(steps, self.nstep) / self.nstep)
            emit(self.progress, self.stage, first + decided, self.n,
                 fraction=(first + min(done, size)) / self.n, label=self.label)

        return on_steps


def validate_grasps(part, poses: HookPoses, config: Config, cache_dir=None,
                    pieces=None, progress=None, variation=None, stage: str = "validate",
                    label: str = "") -> Validation:
    """Validate every grasp of ``poses`` on ``part`` with the configured backend.

    Parameters
    ----------
    part : planning.part.Part
    poses : HookPoses
        k grasps of four hooks.
    config : Config
        Its ``plan`` gives the wire and the outline offset (the default tip length).
    pieces : list, optional
        Precomputed convex pieces (else decomposed, through the cache).
    progress : callable(ProgressEvent), optional
        Told of the compile (on Warp the first step, which loads or compiles the kernels;
        nothing on MuJoCo C) and of the grasps decided (``wiregrasp_batch.progress``).
    variation : variations.WorldVariation, optional
        Each grasp's own friction, density, centre of mass and tip heights (the trials).
    stage, label : str
        The progress stage of the grasps decided ('validate', or 'trials' for a ranking's
        trials) and its label.
    """
    check_lift_is_judgeable(config)
    timings, notes = {}, []
    hit = True
    if pieces is None:  # decomposed here (else the caller timed it)
        t0 = time.perf_counter()
        pieces, hit = decompose_part(part, config.scene, cache_dir)
        timings["decompose"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    report = _Report(progress, len(poses.xy_m), config.sim.nstep, stage, label)
    mjm, info, spec = build_part_scene(part, pieces, poses, config)
    timings["scene"] = time.perf_counter() - t0
    lift = Lift.of(config, mjm, info)
    nthread = os.cpu_count() or 1
    backend = backends.resolve_backend(config.sim.backend)
    if backends.starts_on_cpu(len(poses.xy_m), config.sim, backend, nthread):
        backend = "mujoco"
        notes.append(f"auto: {len(poses.xy_m)} combinations run on MuJoCo C ({nthread} cores), "
                     f"faster than a GPU at that size (--gpu-min-worlds)")
    t0 = time.perf_counter()
    if backend == "mujoco":  # nothing to compile
        report.start()
    else:  # the first Warp step loads (or compiles) the kernels
        report.compile_start()
    if backend == "mujoco":
        result, device = _run_mujoco(lift, poses, config.sim, nthread, notes, report, variation)
    else:
        result, backend, device = _run_warp(lift, poses, config.sim, backend, nthread, notes,
                                            report, variation)
    report.done()
    timings["simulate"] = time.perf_counter() - t0
    notes.extend(result.notes)
    for k, v in result.timings_s.items():
        timings["sim_" + k] = v
    return Validation(result=result, poses=poses, backend=backend, device=device, mjm=mjm,
                      spec=spec, info=info, timings_s=timings, notes=notes,
                      decomposition_cached=hit)


def _part(variation, rows):
    """The variation of some grasps, or None without one."""
    return None if variation is None else variation.take(rows)


def _run_mujoco(lift: Lift, poses, sim, nthread: int, notes: list, report, variation=None):
    """Every grasp on MuJoCo C, ``--max-worlds`` at a time, from one settled state where it
    holds (not with per-grasp physics, which settle each on their own). Returns (result,
    device)."""
    device = f"MuJoCo C, {nthread} threads ({platform.processor() or platform.machine()})"
    n, step = len(poses.xy_m), sim.max_worlds
    settled = (None if variation is not None else
               backends.settle_once(lift, poses, sim, "mujoco", None, notes))
    results = []
    for s in range(0, n, step):
        xy, yaw = poses.xy_m[s:s + step], poses.yaw_rad[s:s + step]
        start = None if settled is None else broadcast(settled, len(xy))
        results.append(run_mujoco(lift, xy, yaw, sim.nstep, nthread, sim.retire_failed, start,
                                  on_steps=report.batch(s, len(xy)),
                                  variation=_part(variation, slice(s, s + step))))
    return backends.concat_results(results), device


def _run_warp(lift: Lift, poses, sim, backend: str, nthread: int, notes: list, report,
              variation=None):
    """Every grasp through one pool of worlds on a Warp device; with ``auto`` on a GPU the
    pool's last running grasps finish on MuJoCo C on all cores. With per-grasp physics
    (``variation``, the trials) each grasp settles on its own, its world taking the grasp's
    physics as it starts it. Returns (result, backend, device)."""
    import warp as wp

    from wiregrasp_batch.physics.warp_batch import resolve_device

    dev = resolve_device(backend)
    device = wp.get_device(dev).name if dev != "cpu" else f"Warp CPU ({platform.machine()})"
    backend = "cuda" if dev.startswith("cuda") else "cpu"
    tail = backends.tail_worlds(sim, backend)
    n = len(poses.xy_m)
    nworld = backends.warp_pool_size(lift.mjm, lift.info, sim, dev, n, notes)
    settled = (None if variation is not None else
               backends.settle_once(lift, poses, sim, backend, dev, notes))
    result, live = backends.run_warp_pool(lift, poses, dev, sim, nworld, tail, notes, settled,
                                          report.batch(0, n), variation)
    handed = 0
    if live is not None:
        backends.finish_on_cpu(result, live, lift, poses, sim.nstep, nthread, variation)
        handed = len(live.worlds)
    if not handed:
        return result, backend, device
    notes.append(f"the last {handed} running grasps finished on MuJoCo C "
                 f"(--cpu-tail-worlds {tail})")
    return result, f"{backend}+mujoco", f"{device}, tail on MuJoCo C ({nthread} threads)"
