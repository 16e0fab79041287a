"""Validation of grasps in physics: decomposition, scene, batched lift, verdicts.

Orchestrates the stages and the backends; returns one :class:`Validation` whatever the backend.
Reads and writes no files except through the decomposition cache.
"""

from __future__ import annotations

import logging
import math
import os
import platform
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from wiregrasp_batch.params import Config
from wiregrasp_batch.physics.verdicts import VerdictParams
from wiregrasp_batch.physics.warp_batch import BatchResult
from wiregrasp_batch.planning.hooks import HookPoses

log = logging.getLogger(__name__)

MAX_BUFFER_RETRIES = 2  # reruns of an overflowing batch, each with doubled buffers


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


def verdict_params(config: Config, info) -> VerdictParams:
    s = config.sim
    return VerdictParams(settle_s=s.settle_s, lift_speed_m_s=s.lift_speed_mm_s * 1e-3,
                         lift_height_m=s.lift_height_mm * 1e-3,
                         slack_m=config.scene.tip_gap_mm * 1e-3,
                         fall_m=s.fall_threshold_mm * 1e-3,
                         tilt_rad=math.radians(s.tilt_threshold_deg),
                         max_speed_m_s=s.max_speed_m_s)


def check_lift_is_judgeable(config: Config) -> None:
    """The hooks must rise well past the fall threshold, or no verdict can be told apart."""
    from wiregrasp_batch.errors import ParamError

    s = config.sim
    rise_mm = min(s.lift_speed_mm_s * (s.lift_s - s.settle_s), s.lift_height_mm)
    need = 2.0 * (s.fall_threshold_mm + config.scene.tip_gap_mm)
    if rise_mm < need:
        raise ParamError(f"--lift-s the hooks rise only {rise_mm:.3g} mm; at least {need:.3g} mm "
                         f"(twice fall threshold + tip gap) is needed to judge a grasp")


MEMORY_BUDGET = 0.6  # fraction of the free device memory one batch may take


def worlds_in_memory_budget(mjm, info, sim, device: str, probe: int = 64) -> int:
    """Most worlds whose Data (with buffers doubled twice for overflow reruns) fit in
    MEMORY_BUDGET of the free device memory, measured by allocating ``probe`` worlds."""
    import mujoco_warp as mjw
    import warp as wp

    from wiregrasp_batch.physics.scene import buffer_sizes

    nconmax, njmax = buffer_sizes(info, sim, 2 ** MAX_BUFFER_RETRIES)
    dev = wp.get_device(device)
    with wp.ScopedDevice(device):
        wp.synchronize()
        free0 = dev.free_memory
        d = mjw.make_data(mjm, nworld=probe, nconmax=nconmax, njmax=njmax)
        wp.synchronize()
        per_world = max((free0 - dev.free_memory) / probe, 1.0)
        del d
    return max(1, int(MEMORY_BUDGET * free0 / per_world))


def resolve_backend(backend: str) -> str:
    """'auto' -> 'cuda' where a CUDA device is present, else 'mujoco' (MuJoCo C on all cores:
    2-4x Warp CPU's speed on the same cores, measured by ``bench``); others unchanged."""
    if backend != "auto":
        return backend
    try:
        from wiregrasp_batch.physics.warp_batch import resolve_device

        return "cuda" if resolve_device("auto").startswith("cuda") else "mujoco"
    except ImportError:  # no warp installed: MuJoCo C needs none
        return "mujoco"


def _tail_worlds(sim, backend: str) -> int:
    """Undecided worlds a batch hands to MuJoCo C (0: none): ``auto`` on a GPU only."""
    return sim.cpu_tail_worlds if sim.backend == "auto" and backend == "cuda" else 0


def starts_on_cpu(n: int, sim, backend: str, ncpu: int) -> bool:
    """Whether ``auto`` on a GPU runs all ``n`` combinations on MuJoCo C from the start: a batch
    of at most ``--gpu-min-worlds`` (default 64 per core) or ``--cpu-tail-worlds`` grasps.
    Measured on an H100 host with 16 cores (angle_block, 10 s lift, docs/gpu_h100_s6): 300
    combinations take 1.75 s on MuJoCo C against 2.73 s on the GPU with the tail handed over,
    1000 take 5.40 s against 5.15 s, 3000 take 19.1 s against 12.0 s; MuJoCo C's rate grows
    with its cores, so the crossover is set per core. ``--cpu-tail-worlds 0`` keeps every
    batch on the GPU."""
    tail = _tail_worlds(sim, backend)
    if not tail:
        return False
    gpu_min = sim.gpu_min_worlds if sim.gpu_min_worlds is not None else 64 * ncpu
    return n <= max(tail, gpu_min)


# Bytes of warp's deterministic sort-reduce workspace per world and constraint row (one
# launch in mujoco_warp's make_constraint): 16384 worlds x 144 rows asked for 3.05e9 bytes on
# an H100 and failed, warp arrays being capped at 2^31 bytes. Deterministic batches are sized
# under it, with a quarter to spare.
DET_BYTES_PER_WORLD_ROW = 1293


def deterministic_max_worlds(njmax: int) -> int:
    """Most worlds of one deterministic-mode batch whose buffers are ``njmax`` rows a world."""
    return max(1, (2 ** 31 - 1) * 3 // 4 // (DET_BYTES_PER_WORLD_ROW * njmax))


def _finish_on_cpu(res: BatchResult, live, mjm, info, xy, yaw, vp, nstep, nthread):
    """Finish a batch's undecided worlds (``live``, a simulation.LiveState handed over by the
    GPU) on MuJoCo C and write their outcome into ``res``; counts are recounted."""
    from wiregrasp_batch.physics.mujoco_c import run_mujoco
    from wiregrasp_batch.physics.verdicts import VERDICT_NAMES

    w = live.worlds
    t = run_mujoco(mjm, info, xy[w], yaw[w], vp, nstep, nthread, True, live)
    for name in ("code", "t_fail_s", "max_tilt_rad", "max_slip_m", "rise_m", "pen_wire_m",
                 "pen_bed_m", "untrusted"):
        getattr(res, name)[w] = getattr(t, name)
    counts = np.bincount(res.code, minlength=4)
    res.counts = {VERDICT_NAMES[k]: int(v) for k, v in enumerate(counts)}
    res.timings_s["cpu_tail"] = t.timings_s["step"]
    return res


def _concat(results) -> BatchResult:
    if len(results) == 1:
        return results[0]

    def cat(name):
        vals = [getattr(r, name) for r in results]
        return None if any(v is None for v in vals) else np.concatenate(vals)

    counts = {}
    for r in results:
        for k, v in r.counts.items():
            counts[k] = counts.get(k, 0) + v
    timings = {}
    for r in results:
        for k, v in r.timings_s.items():
            timings[k] = timings.get(k, 0.0) + v
    return BatchResult(code=cat("code"), t_fail_s=cat("t_fail_s"), max_tilt_rad=cat("max_tilt_rad"),
                       max_slip_m=cat("max_slip_m"), rise_m=cat("rise_m"),
                       pen_wire_m=cat("pen_wire_m"), pen_bed_m=cat("pen_bed_m"),
                       untrusted=cat("untrusted"), counts=counts, timings_s=timings,
                       notes=[n for r in results for n in r.notes])


def validate_grasps(part, offset_m: float, poses: HookPoses, config: Config, cache_dir=None,
                    pieces=None) -> Validation:
    """Validate every grasp of ``poses`` on ``part`` with the configured backend.

    Parameters
    ----------
    part : part.Part
    offset_m : float
        Outline offset of the plan, m (for the default tip length).
    poses : HookPoses
        k grasps of four hooks.
    pieces : list, optional
        Precomputed convex pieces (else decomposed, through the cache).
    """
    from wiregrasp_batch.physics.cache import decompose_cached
    from wiregrasp_batch.physics.scene import buffer_sizes, build_scene

    check_lift_is_judgeable(config)
    timings, notes = {}, []
    t0 = time.perf_counter()
    hit = True
    if pieces is None:
        sp = config.scene
        pieces, hit = decompose_cached(part.vertices, part.faces, sp.coacd_threshold,
                                       sp.max_hull_vertices, sp.max_pieces, cache_dir)
    timings["decompose"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    z_min = float(part.bounds_m[0, 2])
    mjm, info, spec = build_scene(pieces, z_min, offset_m, config.scene, config.sim,
                                  poses.xy_m[0] if len(poses.xy_m) else None,
                                  poses.yaw_rad[0] if len(poses.xy_m) else None)
    timings["scene"] = time.perf_counter() - t0
    vp = verdict_params(config, info)
    sim = config.sim
    nstep = sim.nstep
    backend = resolve_backend(sim.backend)
    tail = _tail_worlds(sim, backend)
    nthread = os.cpu_count() or 1
    if starts_on_cpu(len(poses.xy_m), sim, backend, nthread):
        backend = "mujoco"
        notes.append(f"auto: {len(poses.xy_m)} combinations run on MuJoCo C ({nthread} cores), "
                     f"faster than a GPU at that size (--gpu-min-worlds)")
    t0 = time.perf_counter()
    if backend == "mujoco":
        from wiregrasp_batch.physics.mujoco_c import run_mujoco

        device = f"MuJoCo C, {nthread} threads ({platform.processor() or platform.machine()})"
        results = [run_mujoco(mjm, info, poses.xy_m[s:s + sim.max_worlds],
                              poses.yaw_rad[s:s + sim.max_worlds], vp, nstep, nthread,
                              sim.retire_failed)
                   for s in range(0, len(poses.xy_m), sim.max_worlds)]
    else:
        import warp as wp

        from wiregrasp_batch.physics.warp_batch import WarpBatch, resolve_device

        dev = resolve_device(backend)
        device = wp.get_device(dev).name if dev != "cpu" else f"Warp CPU ({platform.machine()})"
        backend = "cuda" if dev.startswith("cuda") else "cpu"
        results, tails = [], []
        chunk = sim.max_worlds
        if backend == "cuda":
            chunk = min(chunk, worlds_in_memory_budget(mjm, info, sim, dev))
            if chunk < min(sim.max_worlds, len(poses.xy_m)):
                notes.append(f"device memory allows {chunk} worlds at once: batches of {chunk}")
        if sim.deterministic:
            det = deterministic_max_worlds(buffer_sizes(info, sim, 2 ** MAX_BUFFER_RETRIES)[1])
            if det < min(chunk, len(poses.xy_m)):
                notes.append(f"--deterministic: batches of {det} worlds (its sort workspace "
                             f"must stay under 2 GiB)")
            chunk = min(chunk, det)
        # A batch's tail finishes on MuJoCo C in a thread (the rollout releases the GIL) while
        # the device runs the next batch; that tail leaves one core to the thread driving it.
        with ThreadPoolExecutor(max_workers=1) as pool:
            for s in range(0, len(poses.xy_m), chunk):
                xy, yaw = poses.xy_m[s:s + chunk], poses.yaw_rad[s:s + chunk]
                for attempt in range(MAX_BUFFER_RETRIES + 1):
                    nconmax, njmax = buffer_sizes(info, sim, 2 ** attempt)
                    batch = WarpBatch(mjm, info, xy, yaw, vp, dev, nconmax, njmax,
                                      sim.retire_failed, sim.deterministic)
                    res = batch.run(nstep, handover_live=tail)
                    if not batch.overflowed():
                        break
                    if attempt < MAX_BUFFER_RETRIES:
                        notes.append(f"worlds {s}..{s + len(xy) - 1}: contact/constraint buffer "
                                     f"overflow at nconmax={nconmax}, njmax={njmax}; rerun with "
                                     f"doubled buffers")
                    else:
                        notes.append(f"worlds {s}..{s + len(xy) - 1}: buffers still overflowing "
                                     f"at nconmax={nconmax}, njmax={njmax}; affected worlds are "
                                     f"marked unstable")
                if batch.live is not None:
                    last = s + chunk >= len(poses.xy_m)
                    tails.append(pool.submit(_finish_on_cpu, res, batch.live, mjm,
                                             info, xy, yaw, vp, nstep,
                                             nthread if last else max(1, nthread - 1)))
                    notes.append(f"worlds {s}..{s + len(xy) - 1}: the last "
                                 f"{len(batch.live.worlds)} undecided finished on MuJoCo C from "
                                 f"step {batch.live.step} (--cpu-tail-worlds {tail})")
                results.append(res)  # completed in place by its tail, if it has one
                del batch
            for f in tails:
                f.result()
        if tails:
            backend, device = (f"{backend}+mujoco",
                               f"{device}, tail on MuJoCo C ({nthread} threads)")
    timings["simulate"] = time.perf_counter() - t0
    result = _concat(results)
    notes.extend(result.notes)
    for k, v in result.timings_s.items():
        timings["sim_" + k] = v
    return Validation(result=result, poses=poses, backend=backend, device=device, mjm=mjm,
                      spec=spec, info=info, timings_s=timings, notes=notes,
                      decomposition_cached=hit)
