"""Which backend runs a validation, in a pool of how many worlds, and the hand-over between them.

Each decision is a small function of its own: the backend ``auto`` picks, whether a small run
goes to MuJoCo C from the start, how many worlds fit the device memory and deterministic mode's
workspace, settling once, the Warp pool with its overflow reruns, and the pool's tail finished
on MuJoCo C. The Warp pool (``warp_batch``, which imports warp and mujoco_warp) is imported
where a Warp backend runs, so that MuJoCo C needs neither.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import sys

import numpy as np

from wiregrasp_batch.physics.codes import UNDECIDED
from wiregrasp_batch.physics.mujoco_c import run_mujoco, settle_mujoco
from wiregrasp_batch.physics.scene import buffer_sizes
from wiregrasp_batch.physics.settle import (
    displacement_bound_m,
    part_radius_m,
    settle_steps,
    settled_start_holds,
)
from wiregrasp_batch.physics.types import RESULT_FIELDS, BatchResult
from wiregrasp_batch.physics.verdicts import count_verdicts

MAX_BUFFER_RETRIES = 2  # reruns of an overflowing batch, each with doubled buffers
# A part on a plate that moves more than this while settling (any point of it) does not rest as
# placed: said in a note (a resting part moves micrometres: docs/performance.md, "Colliders").
PLATE_REST_M = 0.1e-3
MEMORY_BUDGET = 0.6  # fraction of the free device memory one batch may take
# Bytes of warp's deterministic sort-reduce workspace per world and constraint row (one
# launch in mujoco_warp's make_constraint): 16384 worlds x 144 rows asked for 3.05e9 bytes on
# an H100 and failed, warp arrays being capped at 2^31 bytes. Deterministic batches are sized
# under it, with a quarter to spare.
DET_BYTES_PER_WORLD_ROW = 1293


def cuda_driver_present() -> bool:
    """Whether the NVIDIA driver's library loads here, as Warp looks for it: without it there
    is no CUDA device (and starting Warp prints a warning saying so)."""
    for name in ("libcuda.so", "libcuda.so.1", "nvcuda.dll"):
        try:
            ctypes.CDLL(name)
        except OSError:
            continue
        return True
    return False


@contextlib.contextmanager
def _native_stderr_silenced(silence: bool):
    """File descriptor 2 on /dev/null while ``silence`` (what native code prints to stderr
    goes nowhere), restored after."""
    if not silence:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def start_warp() -> None:
    """Start Warp (``wp.init``), quietly: no line per kernel loaded, and where no CUDA driver
    exists no warning that it found none (a run on the CPU needs none)."""
    import warp as wp

    wp.config.log_level = logging.WARNING  # no "module ... load took" line per kernel
    with _native_stderr_silenced(not cuda_driver_present()):
        wp.init()


def resolve_backend(backend: str) -> str:
    """'auto' -> 'cuda' where a CUDA device is present, else 'mujoco' (MuJoCo C on all cores:
    2-4x Warp CPU's speed on the same cores, measured by ``bench``); others unchanged. Without
    a CUDA driver Warp is not even started."""
    if backend != "auto":
        return backend
    if not cuda_driver_present():
        return "mujoco"
    try:
        from wiregrasp_batch.physics.warp_batch import resolve_device

        return "cuda" if resolve_device("auto").startswith("cuda") else "mujoco"
    except ImportError:  # no warp installed: MuJoCo C needs none
        return "mujoco"


def tail_worlds(sim, backend: str) -> int:
    """Undecided worlds a batch hands to MuJoCo C (0: none): ``auto`` on a GPU only."""
    return sim.cpu_tail_worlds if sim.backend == "auto" and backend == "cuda" else 0


def starts_on_cpu(n: int, sim, backend: str, ncpu: int) -> bool:
    """Whether ``auto`` on a GPU runs all ``n`` combinations on MuJoCo C from the start: a batch
    of at most ``--gpu-min-worlds`` (default 64 per core) or ``--cpu-tail-worlds`` grasps.
    Measured on an H100 host with 16 cores (angle_block, 10 s lift, docs/performance.md): 300
    combinations take 1.75 s on MuJoCo C against 2.73 s on the GPU with the tail handed over,
    1000 take 5.40 s against 5.15 s, 3000 take 19.1 s against 12.0 s; MuJoCo C's rate grows
    with its cores, so the crossover is set per core. ``--cpu-tail-worlds 0`` keeps every
    batch on the GPU."""
    tail = tail_worlds(sim, backend)
    if not tail:
        return False
    gpu_min = sim.gpu_min_worlds if sim.gpu_min_worlds is not None else 64 * ncpu
    return n <= max(tail, gpu_min)


def worlds_in_memory_budget(mjm, info, sim, device: str, probe: int = 64) -> int:
    """Most worlds whose Data (with buffers doubled twice for overflow reruns) fit in
    MEMORY_BUDGET of the free device memory, measured by allocating ``probe`` worlds."""
    import mujoco_warp as mjw
    import warp as wp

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


def deterministic_max_worlds(njmax: int) -> int:
    """Most worlds of one deterministic-mode batch whose buffers are ``njmax`` rows a world."""
    return max(1, (2 ** 31 - 1) * 3 // 4 // (DET_BYTES_PER_WORLD_ROW * njmax))


def warp_pool_size(mjm, info, sim, device: str, n: int, notes: list) -> int:
    """Worlds of the Warp pool for ``n`` grasps: ``--max-worlds``, capped by the device memory
    budget on a GPU and by deterministic mode's workspace; each cap that bites adds a note."""
    chunk = sim.max_worlds
    if device != "cpu":
        chunk = min(chunk, worlds_in_memory_budget(mjm, info, sim, device))
        if chunk < min(sim.max_worlds, n):
            notes.append(f"device memory allows {chunk} worlds at once: a pool of {chunk}")
    if sim.deterministic:
        det = deterministic_max_worlds(buffer_sizes(info, sim, 2 ** MAX_BUFFER_RETRIES)[1])
        if det < min(chunk, n):
            notes.append(f"--deterministic: a pool of {det} worlds (its sort workspace must "
                         f"stay under 2 GiB)")
        chunk = min(chunk, det)
    return chunk


def settled_start(live, code: int, mjm, info, tip_gap_m: float, notes: list):
    """``live`` (one world's state at the end of settling, ``code`` its verdict) if every
    world may start from it, else None with a note (then every world settles on its own): the
    settling world failed or overflowed its buffers, or its part moved more than half the tip
    gap (``settle.settled_start_holds``: a hook might have touched it somewhere)."""
    if code != UNDECIDED or bool(live.untrusted[0]):
        notes.append("settling once: the settling world failed or overflowed its buffers; "
                     "every world settles on its own")
        return None
    geoms = mjm.geom_bodyid == info.part_body
    qa = info.part_qposadr
    moved = displacement_bound_m(live.qpos[0, qa:qa + 7], mjm.qpos0[qa:qa + 7],
                                 part_radius_m(mjm.geom_pos[geoms], mjm.geom_rbound[geoms]))
    holds = settled_start_holds(moved, tip_gap_m)
    if not info.powder and moved > PLATE_REST_M:
        notes.append(f"on the plate the part does not rest as placed: it moved up to "
                     f"{moved * 1e3:.3g} mm while settling, and its tilt is measured from where "
                     f"it came to rest (--orientation flat lays it on its largest stable face; "
                     f"--bed powder holds it as printed)"
                     + ("" if holds else "; every world settles on its own"))
    elif not holds:
        notes.append(f"settling once: the part moved up to {moved * 1e3:.3g} mm while settling, "
                     f"over half the {tip_gap_m * 1e3:g} mm tip gap: every world settles on "
                     f"its own")
    return live if holds else None


def settle_once(lift, poses, sim, backend: str, device: str | None, notes: list):
    """With ``settle_once`` (the default; ``--settle-each-world`` turns it off) and two or more
    grasps: one world settled on the backend that lifts them (MuJoCo C, or the Warp
    ``device``), as a one-world LiveState every world starts from; None where each world
    settles on its own (:func:`settled_start`). ``lift``: the ``types.Lift``."""
    if not sim.settle_once or len(poses.xy_m) < 2:
        return None
    nsettle = settle_steps(lift.motion.settle_s, sim.timestep_s)
    xy, yaw = poses.xy_m[0], poses.yaw_rad[0]
    if backend == "mujoco":
        live, code, _ = settle_mujoco(lift, xy, yaw, nsettle)
    else:
        from wiregrasp_batch.physics.warp_batch import settle_warp

        live, code, _ = settle_warp(lift, xy, yaw, device, *buffer_sizes(lift.info, sim),
                                    nsettle, sim.nstep, sim.deterministic)
    return settled_start(live, code, lift.mjm, lift.info, lift.rules.slack_m, notes)


def run_warp_pool(lift, poses, device: str, sim, nworld: int, handover_live: int, notes: list,
                  settled=None, on_steps=None, variation=None):
    """Every grasp of ``poses`` through one Warp pool of ``nworld`` worlds
    (``warp_batch.WarpBatch``; ``lift``: the ``types.Lift``); the grasps whose contact or
    constraint buffers overflowed are run again in a pool with doubled buffers
    (``MAX_BUFFER_RETRIES`` times at most; then they stay untrusted, hence unstable).

    ``settled``: the one-world state every grasp starts from (:func:`settle_once`), or None.
    ``handover_live`` > 0: the first pool stops once at most that many grasps are running and
    the queue is empty. ``on_steps(steps done, grasps collected)`` is told the first pool's
    progress (``WarpBatch.run``). ``variation``: each grasp's physics (trials; then no shared
    settled state). Returns (BatchResult of every grasp, LiveState or
    None: the running grasps handed over, to finish with :func:`finish_on_cpu`)."""
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    todo, res, live = np.arange(len(poses.xy_m)), None, None
    for attempt in range(MAX_BUFFER_RETRIES + 1):
        buffers = buffer_sizes(lift.info, sim, 2 ** attempt)
        var = None if variation is None else variation.take(todo)

        def make(n, rows=todo, buffers=buffers, var=var):
            return WarpBatch(lift, poses.xy_m[rows], poses.yaw_rad[rows], device, buffers,
                             sim.retire_failed, sim.deterministic, settled, n, var)

        pool, got, nworld = _pool_that_fits(
            make, min(nworld, len(todo)), sim.nstep, handover_live if attempt == 0 else 0,
            on_steps if attempt == 0 else None, notes)
        bad = pool.overflowed_grasps()
        if attempt == 0:
            res, live = got, pool.live
            live, bad = _keep_trusted(live, bad)
        else:
            _write_rows(res, todo, got)
        if not len(bad):
            break
        what = ("rerun with doubled buffers" if attempt < MAX_BUFFER_RETRIES else
                "their grasps are marked unstable")
        notes.append(f"{len(bad)} grasps' contact/constraint buffers overflowed at "
                     f"nconmax={buffers[0]}, njmax={buffers[1]}; {what}")
        todo = todo[bad]
    res.counts = count_verdicts(res.code)
    return res, live


def allocation_failed(error: Exception) -> bool:
    """Whether ``error`` is Warp's (or the CUDA driver's) failure to allocate device memory."""
    text = str(error).lower()
    return "failed to allocate" in text or "out of memory" in text


def _pool_that_fits(make, nworld: int, nstep: int, handover_live: int, on_steps,
                    notes: list):
    """A Warp pool of ``nworld`` worlds (``make(nworld)``) run for ``nstep`` steps; where the
    device cannot allocate it (a pool the memory estimate let through: deterministic mode's sort
    workspace, another process on the GPU), the pool is halved and run again, with a note,
    down to one world. Returns (the pool, its BatchResult, the worlds it had)."""
    import gc

    nworld = max(1, nworld)
    while True:
        try:
            pool = make(nworld)
            return pool, pool.run(nstep, handover_live=handover_live, on_steps=on_steps), nworld
        except RuntimeError as e:
            if not (nworld > 1 and allocation_failed(e)):
                raise
            pool = None
            gc.collect()
            half = nworld // 2
            notes.append(f"the device could not allocate a pool of {nworld} worlds "
                         f"({' '.join(str(e).split())[:120]}): a pool of {half}")
            nworld = half


def _keep_trusted(live, bad):
    """A first pool's hand-over without its overflowed grasps, which join ``bad`` (indices
    into the pool's grasps) to run again. Returns (LiveState or None, bad)."""
    if live is None or not live.untrusted.any():
        return live, bad
    bad = np.union1d(bad, live.worlds[live.untrusted])
    keep = np.flatnonzero(~live.untrusted)
    return (live.take(keep) if len(keep) else None), bad


def _write_rows(res: BatchResult, rows, got: BatchResult) -> None:
    """Write a rerun's results (``got``, one per grasp of ``rows``) into ``res``."""
    for name in RESULT_FIELDS:
        getattr(res, name)[rows] = getattr(got, name)
    res.notes.extend(got.notes)


def finish_on_cpu(res: BatchResult, live, lift, poses, nstep: int, nthread: int,
                  variation=None):
    """Finish a batch's undecided worlds (``live``, a LiveState handed over by the GPU) on
    MuJoCo C and write their outcome into ``res``; counts are recounted. ``lift``: the
    ``types.Lift``; ``poses``: every grasp's; ``variation``: every grasp's physics (trials), or
    None."""
    w = live.worlds
    t = run_mujoco(lift, poses.xy_m[w], poses.yaw_rad[w], nstep, nthread, True, live,
                   variation=None if variation is None else variation.take(w))
    for name in RESULT_FIELDS:
        getattr(res, name)[w] = getattr(t, name)
    res.counts = count_verdicts(res.code)
    res.timings_s["cpu_tail"] = t.timings_s["step"]
    return res


def concat_results(results) -> BatchResult:
    """Batches' results in order as one; counts and timings summed."""
    if len(results) == 1:
        return results[0]

    def cat(name):
        vals = [getattr(r, name) for r in results]
        return None if any(v is None for v in vals) else np.concatenate(vals)

    def add(dicts, zero):
        out = {}
        for d in dicts:
            for k, v in d.items():
                out[k] = out.get(k, zero) + v
        return out

    return BatchResult(**{name: cat(name) for name in RESULT_FIELDS},
                       counts=add((r.counts for r in results), 0),
                       timings_s=add((r.timings_s for r in results), 0.0),
                       notes=[n for r in results for n in r.notes])
