"""``bench``: simulation throughput (Warp vs MuJoCo C on the same worlds), end-to-end split,
the ranking's trials on both, planning rate and device memory per world. Writes bench.json and
bench.md. Speed is measured here, never asserted in tests.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import os
import platform
import time
from dataclasses import dataclass
from math import comb

import numpy as np

from wiregrasp_batch import lazy
from wiregrasp_batch.errors import ParamError
from wiregrasp_batch.files import write_atomic
from wiregrasp_batch.params import (
    BACKENDS,
    Config,
    PlanParams,
    SimParams,
    TrialParams,
    check_range,
)
from wiregrasp_batch.physics.backends import worlds_in_memory_budget
from wiregrasp_batch.physics.cache import decompose_part
from wiregrasp_batch.physics.drive import check_lift_is_judgeable
from wiregrasp_batch.physics.mujoco_c import run_mujoco
from wiregrasp_batch.physics.scene import buffer_sizes
from wiregrasp_batch.physics.types import Lift
from wiregrasp_batch.physics.validate import build_part_scene
from wiregrasp_batch.pipeline import prepare, rank, validate
from wiregrasp_batch.planning.plan import plan_file
from wiregrasp_batch.planning.quadruples import select_subset
from wiregrasp_batch.versions import package_version


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _versions() -> dict:
    """bench.json's versions: Python's and the packages' by distribution name (None: not
    installed; ``versions.package_version``)."""
    out = {"python": platform.python_version()}
    out.update({name: package_version(name)
                for name in ("warp-lang", "mujoco", "mujoco-warp", "numpy", "coacd")})
    return out


def prepare_part(path, cache_dir, config: Config):
    """A bench part: every valid quadruple prepared (pipeline.prepare), its scene, and the
    decomposition timed cold (CoACD's time when the cache entry was made) and from the cache.

    Returns (Prepared, MjModel, SceneInfo, timings dict)."""
    every = dataclasses.replace(config, sim=dataclasses.replace(config.sim,
                                                                max_combinations=None))
    prep = prepare(path, every, cache_dir=cache_dir)
    t_cached = prep.timings_s.get("decompose", 0.0)
    if prep.pieces is not None and not prep.decomposition_cached:
        t0 = time.perf_counter()  # once more, from the cache it has just written
        decompose_part(prep.part, config.scene, cache_dir)
        t_cached = time.perf_counter() - t0
    t0 = time.perf_counter()
    mjm, info = None, None
    if prep.pieces is not None:
        mjm, info, _ = build_part_scene(prep.part, prep.pieces, prep.poses, config)
    t_scene = time.perf_counter() - t0
    return prep, mjm, info, {"plan": prep.timings_s["plan"],
                             "decompose": prep.timings_s.get("decompose", 0.0),
                             "decompose_cached": prep.decomposition_cached,
                             "decompose_cold": prep.decompose_cold_s,
                             "decompose_from_cache": t_cached, "scene": t_scene}


def device_array_bytes(batch) -> int:
    """Bytes of every device array a WarpBatch holds (mujoco_warp Data and its own), counted
    from the arrays themselves: exact, unlike free-memory differences, which move in the
    allocator's pool granularity."""
    wp = lazy.warp
    seen, total = set(), 0

    def add(obj):
        nonlocal total
        if isinstance(obj, wp.array):
            if id(obj) not in seen:
                seen.add(id(obj))
                total += int(obj.capacity or 0)
        elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            for f in dataclasses.fields(obj):
                add(getattr(obj, f.name, None))

    add(batch.d)
    for v in vars(batch).values():
        if isinstance(v, wp.array):
            add(v)
    return total


def _tile(poses, n):
    k = np.arange(n) % len(poses.xy_m)
    return poses.xy_m[k], poses.yaw_rad[k]


def _warp_setup(lift: Lift, poses, config: Config, sizes, nstep: int):
    """The Warp device, its buffers, the sizes that fit its memory budget, and the compile time
    of a small warm-up batch. Returns (device, (nconmax, njmax), sizes, compile s)."""
    warp_batch = lazy.warp_batch
    dev = warp_batch.resolve_device(config.sim.backend if config.sim.backend != "mujoco"
                                    else "auto")
    bufs = buffer_sizes(lift.info, config.sim)
    if dev != "cpu":  # sizes past the memory budget are left out, with a line
        cap = worlds_in_memory_budget(lift.mjm, lift.info, config.sim, dev)
        for n in [n for n in sizes if n > cap]:
            print(f"bench: {n} worlds do not fit the device memory budget ({cap}), skipped",
                  flush=True)
        sizes = [n for n in sizes if n <= cap]
    warm = warp_batch.WarpBatch(lift, *_tile(poses, 8), dev, bufs)
    t0 = time.perf_counter()
    warm.run(min(nstep, 2 * 100 + 1))
    return dev, bufs, sizes, time.perf_counter() - t0


def _warp_row(lift: Lift, xy, yaw, dev, bufs, nstep: int) -> dict:
    """Raw physics on Warp: every world simulated to the end (failed worlds are not parked)."""
    wp = lazy.warp
    n = len(xy)
    free0 = wp.get_device(dev).free_memory if dev != "cpu" else None
    b = lazy.warp_batch.WarpBatch(lift, xy, yaw, dev, bufs, retire=False)
    free1 = wp.get_device(dev).free_memory if dev != "cpu" else None
    res = b.run(nstep)
    t = res.timings_s
    return {"warp_device": dev, "warp_step_s": t["step"], "warp_capture_s": t.get("capture", 0.0),
            "warp_first_step_s": t["first_step"],
            "warp_world_steps_per_s": n * (nstep - 1) / t["step"],
            "warp_overflow": bool(b.overflowed()), "warp_success": int(res.counts["success"]),
            "device_bytes_per_world": None if free0 is None else (free0 - free1) / n,
            "array_bytes_per_world": device_array_bytes(b) / n}


def _mujoco_row(lift: Lift, xy, yaw, mujoco_nstep: int) -> dict:
    """Raw physics on MuJoCo C, all cores, on at most 4096 of the same worlds."""
    nm = min(len(xy), 4096)
    t0 = time.perf_counter()
    run_mujoco(lift, xy[:nm], yaw[:nm], mujoco_nstep, retire=False)
    dt = time.perf_counter() - t0
    return {"mujoco_nworld": nm, "mujoco_nstep": mujoco_nstep, "mujoco_s": dt,
            "mujoco_world_steps_per_s": nm * mujoco_nstep / dt}


def sim_throughput(mjm, info, poses, config: Config, sizes, nstep: int, mujoco_nstep: int,
                   backends=("warp", "mujoco"), on_row=None):
    """World-steps/s per nworld for the Warp backend and MuJoCo C on the same worlds.

    ``on_row(row)`` is called after each size, so a run cut short keeps what it measured.
    Returns (rows, compile s of the Warp warm-up or None).
    """
    lift = Lift.of(config, mjm, info)
    rows, t_compile = [], None
    if "warp" in backends:
        dev, bufs, sizes, t_compile = _warp_setup(lift, poses, config, sizes, nstep)
    for n in sizes:
        row = {"nworld": int(n)}
        xy, yaw = _tile(poses, n)
        if "warp" in backends:
            row.update(_warp_row(lift, xy, yaw, dev, bufs, nstep))
        if "mujoco" in backends:
            row.update(_mujoco_row(lift, xy, yaw, mujoco_nstep))
        for k in ("warp", "mujoco"):  # whole lifts at the default length
            if f"{k}_world_steps_per_s" in row:
                row[f"{k}_combinations_per_s"] = row[f"{k}_world_steps_per_s"] / config.sim.nstep
        if "warp_world_steps_per_s" in row and "mujoco_world_steps_per_s" in row:
            row["ratio"] = row["warp_world_steps_per_s"] / row["mujoco_world_steps_per_s"]
        rows.append(row)
        if on_row is not None:
            on_row(row)
    return rows, t_compile


def end_to_end(path, config: Config, cache_dir, max_combinations, prepared=None):
    """A part's validation (all valid quadruples, or a seeded subset) split by stage.

    ``prepared``: the part's :func:`prepare_part` result when the caller has it (not planned
    again). Returns (row, verdict codes)."""
    prep, _, info, t = prepared or prepare_part(path, cache_dir, config)
    prep = prep.subset(max_combinations or None, 0)
    t0 = time.perf_counter()
    v = validate(prep, config, cache_dir)
    wall = time.perf_counter() - t0
    return {"part": os.path.basename(path), "n_combinations": prep.n_grasps,
            "sim_seconds": config.sim.nstep * config.sim.timestep_s, "wall_s": wall,
            "grasps_per_s": prep.n_grasps / wall if wall > 0 else None,
            "early_success": config.sim.early_success,
            "plan_s": t["plan"], "decompose_first_s": t["decompose"],
            "decompose_first_cached": t["decompose_cached"],
            # CoACD's wall time when the cache entry was made (this run's if it was a miss;
            # None for entries older than the record), and a load from the cache
            "decompose_cold_s": t.get("decompose_cold"),
            "decompose_cached_s": t.get("decompose_from_cache"),
            "stages_s": {k: round(float(x), 4) for k, x in v.timings_s.items()},
            "n_success": v.result.counts["success"], "backend": v.backend,
            "device": v.device, "n_pieces": info.npieces,
            "retire_failed": config.sim.retire_failed, "counts": v.result.counts}, v.result.code


def planning_rate(paths, params: PlanParams):
    rows = []
    for p in paths:
        t0 = time.perf_counter()
        _, plan = plan_file(p, params)
        dt = time.perf_counter() - t0
        n_use = int(plan.candidates.usable.sum())
        rows.append({"part": os.path.basename(p), "plan_s": dt,
                     "quadruples_s": plan.timings_s["quadruples"], "n_quadruples":
                     len(plan.quadruples), "combos_per_s": comb(n_use, 4) / max(
                         plan.timings_s["quadruples"], 1e-9)})
    return rows


# Default nworld sizes: on a GPU up to where the targets were reached on an H100 (10x MuJoCo C
# at 32768 worlds) and past it, as memory allows; on a CPU what finishes in minutes.
GPU_SIZES = (256, 1024, 4096, 8192, 16384, 32768, 65536)
CPU_SIZES = (16, 64, 256)


def rule_rows(part, prepared, backend: str, lift_s, cache_dir, n_combinations,
              mujoco_combinations, on_row=None) -> dict:
    """End to end with the early success rule and with ``--full-lift`` side by side on
    ``backend`` (``auto``: as ``run`` runs it), on the same grasps (every valid quadruple of the
    part, or a seeded subset of ``n_combinations``), and where ``mujoco_combinations`` (a
    seeded subset of those grasps; 0: none) also on MuJoCo C with the early rule: grasps/s of
    each, the verdicts the full lift and MuJoCo C share with the early rule's, and how many
    early successes fail in the full lift.

    ``prepared``: the part's :func:`prepare_part` result. ``on_row(key, row)`` after each run
    (the slowest, the full lift, last). Returns {"early": row, "mujoco": row, "full_lift": row}
    (each present if run)."""
    prep, mjm, info, t = prepared
    prep = prep.subset(n_combinations or None, 0)
    prepared = (prep, mjm, info, t)
    rows, codes = {}, {}
    runs = [("early", {"backend": backend}, None)]
    if mujoco_combinations:
        runs.append(("mujoco", {"backend": "mujoco"}, mujoco_combinations))
    runs.append(("full_lift", {"backend": backend, "early_success": False}, None))
    for key, sim_kw, k in runs:
        config = Config(sim=SimParams(lift_s=lift_s, **sim_kw))
        rows[key], codes[key] = end_to_end(part, config, cache_dir, k, prepared)
        if key != "early":
            sel = select_subset(prep.n_grasps, k, 0)
            early = codes["early"][sel]
            rows[key]["verdicts_equal_to_early"] = float(np.mean(codes[key] == early))
            rows[key]["early_successes_failing"] = int(np.count_nonzero(
                (early == 0) & (codes[key] != 0)))
            rows[key]["early_grasps_per_s_over_this"] = (
                rows["early"]["grasps_per_s"] / rows[key]["grasps_per_s"])
        if on_row is not None:
            on_row(key, rows[key])
    return rows


def default_part() -> str:
    """The benchmark's default part, angle_block: installed with the package as
    ``wiregrasp_batch.scenes``, or in ``scenes/`` beside the package in a source checkout."""
    name = os.path.join("parts", "trimesh__angle_block.STL")
    try:
        return str(importlib.resources.files("wiregrasp_batch.scenes") / name)
    except ModuleNotFoundError:  # running from a source checkout
        return os.path.join(os.path.dirname(os.path.dirname(__file__)), "scenes", name)


@dataclass(frozen=True)
class BenchOptions:
    """What ``bench`` measures, as its options give it (each checked on construction, a
    :class:`~wiregrasp_batch.errors.ParamError` naming the option).

    Attributes
    ----------
    sizes : tuple of int or None
        nworld sizes of the throughput rows (None: :data:`GPU_SIZES` on a GPU, as memory
        allows, else :data:`CPU_SIZES`).
    nstep, mujoco_nstep : int
        Warp and MuJoCo C steps per size.
    lift_s : float
        Simulated seconds of the end-to-end and ranking rows.
    e2e_combinations : int
        Quadruples of the first part's end to end (0: no end to end).
    rank_top, trials : int
        The ranking row: the first part's ``rank_top`` best nominal successes (0: no row),
        ``trials`` trials each.
    rank_combinations : int or None
        Quadruples validated nominally to find them (None: 4 x ``rank_top``; 0: all).
    rule_combinations : int or None
        Grasps of every part's end to end with and without the early success rule (None:
        every valid quadruple on a GPU, 256 on a CPU; 0: none).
    mujoco_combinations : int
        On a GPU, of those grasps the seeded subset also run on MuJoCo C (0: none).
    backend : str
        The Warp side of the comparisons (``params.BACKENDS``; the rules rows run as ``run
        --backend`` would).
    """

    sizes: tuple | None = None
    nstep: int = 1001
    mujoco_nstep: int = 200
    lift_s: float = 10.0
    e2e_combinations: int = 300
    rank_top: int = 0
    trials: int = 8
    rank_combinations: int | None = None
    rule_combinations: int | None = None
    mujoco_combinations: int = 2048
    backend: str = "auto"

    def __post_init__(self):
        check_range("--lift-s", self.lift_s, 0.01, 1000.0)
        for n in self.sizes or ():
            check_range("--sizes", n, 1, 1 << 22)
        check_range("--nstep", self.nstep, 2, 10 ** 7)
        check_range("--mujoco-nstep", self.mujoco_nstep, 1, 10 ** 7)
        check_range("--e2e-combinations", self.e2e_combinations, 0, 1 << 22)
        check_range("--rank-top", self.rank_top, 0, 1 << 22)
        check_range("--trials", self.trials, 1, 4096)
        check_range("--rank-combinations", self.rank_n, 0, 1 << 22)
        if self.rule_combinations is not None:
            check_range("--rule-combinations", self.rule_combinations, 0, 1 << 31)
        check_range("--mujoco-combinations", self.mujoco_combinations, 0, 1 << 31)
        if self.backend not in BACKENDS:
            raise ParamError(f"--backend must be one of {', '.join(BACKENDS)}")
        if self.e2e_combinations or self.rank_top:  # now, not minutes later
            check_lift_is_judgeable(Config(sim=SimParams(lift_s=self.lift_s)))

    @property
    def rank_n(self) -> int:
        """Quadruples validated nominally for the ranking row."""
        return 4 * self.rank_top if self.rank_combinations is None else self.rank_combinations


def run_bench(parts, out_dir, options: BenchOptions | None = None, cache_dir=None) -> dict:
    """Every measurement of ``bench`` (:class:`BenchOptions`, default the defaults) of
    ``parts`` into ``out_dir`` (bench.json, bench.md rewritten after each). Returns bench.json's
    document."""
    o = options or BenchOptions()
    os.makedirs(out_dir, exist_ok=True)
    config = Config(sim=SimParams(backend=o.backend))
    doc, backend = _machine(config, o.backend)
    doc["sizes"] = list(o.sizes or (GPU_SIZES if doc["gpu"] else CPU_SIZES))
    doc["planning"] = planning_rate(parts, config.plan)
    _save(doc, out_dir)
    for p in parts:
        prepared = prepare_part(p, cache_dir, config)
        if prepared[0].n_grasps == 0:
            print(f"bench: {os.path.basename(p)}: no valid quadruple, skipped"
                  + (" (and no end to end, which runs on the first part)" if p == parts[0]
                     else ""), flush=True)
            continue
        entry = _throughput_rows(doc, out_dir, p, prepared, config, o)
        if p == parts[0] and o.e2e_combinations:
            # Right after the first part (kernels compiled): a run cut short keeps it.
            _end_to_end_rows(doc, out_dir, p, prepared, backend, o.lift_s, cache_dir,
                             o.e2e_combinations)
        _part_rule_rows(doc, out_dir, entry, p, prepared, o.backend, o.lift_s, cache_dir,
                        o.rule_combinations, o.mujoco_combinations)
        if p == parts[0] and o.rank_top:
            _part_ranking_row(doc, out_dir, p, prepared, backend, o.lift_s, cache_dir,
                              (o.rank_top, o.trials, o.rank_n))
    return doc


def _machine(config: Config, backend: str):
    """bench.json's head (CPU, versions, GPU, the lift's steps) and the Warp side of every
    comparison ('cuda' or 'cpu'; ``backend`` 'auto' and 'mujoco': CUDA where present)."""
    doc = {"cpu": _cpu_name(), "cpu_cores": os.cpu_count(), "versions": _versions(),
           "timestep_s": config.sim.timestep_s, "lift_s_default": config.sim.lift_s,
           "lift_steps": config.sim.nstep, "parts": []}
    try:
        dev = lazy.warp_batch.resolve_device(backend if backend != "mujoco" else "auto")
        doc["gpu"] = lazy.warp.get_device(dev).name if dev != "cpu" else None
        backend = "cpu" if dev == "cpu" else "cuda"
    except Exception:  # noqa: BLE001 - report what is there
        doc["gpu"] = None
    return doc, backend


def _throughput_rows(doc, out_dir, part, prepared, config: Config, o: BenchOptions) -> dict:
    """A part's entry of bench.json with its throughput rows (saved after each)."""
    prep, mjm, info, t = prepared
    entry = {"part": os.path.basename(part), "n_pieces": info.npieces,
             "n_quadruples": len(prep.poses.xy_m), "compile_and_first_steps_s": None,
             "prepare_s": t, "throughput": []}
    doc["parts"].append(entry)

    def on_row(row):
        entry["throughput"].append(row)
        print("bench:", entry["part"], json.dumps(row), flush=True)
        _save(doc, out_dir)

    _, entry["compile_and_first_steps_s"] = sim_throughput(
        mjm, info, prep.poses, config, doc["sizes"], o.nstep, o.mujoco_nstep, on_row=on_row)
    _save(doc, out_dir)
    return entry


def _part_ranking_row(doc, out_dir, part, prepared, backend, lift_s, cache_dir, ranking):
    """The first part's :func:`ranking_row` into ``doc["ranking"]``, saved."""
    doc["ranking"] = ranking_row(part, prepared, backend, lift_s, cache_dir, *ranking)
    print("bench: ranking", json.dumps(doc["ranking"]), flush=True)
    _save(doc, out_dir)


def ranking_row(part, prepared, backend, lift_s, cache_dir, rank_top: int, trials: int,
                combinations: int | None) -> dict:
    """The ranking of a part's best nominal successes, timed on the Warp backend and on MuJoCo C
    side by side (on a GPU also as ``auto`` runs it: the tail on MuJoCo C).

    ``combinations`` quadruples (a seeded subset; None or 0: all) are validated once on the
    Warp backend; of its successes, the ``rank_top`` with the largest nominal margin get
    ``trials`` trials each, one ``pipeline.rank`` per backend, after that nominal validation
    (kernels loaded). Returns the row: seconds, backends, ratio, agreement of the trials'
    verdicts and of the best grasp."""
    prep = prepared[0].subset(combinations or None, 0)
    # one round of a fixed number of trials: the same lifts on both backends
    tp = TrialParams(trials=trials, rank_top=rank_top, race=False, max_trials=max(trials, 1),
                     trial_budget=max(trials * rank_top, trials, 1))
    config = Config(sim=SimParams(lift_s=lift_s, backend=backend), trials=tp)
    t0 = time.perf_counter()
    nominal = validate(prep, config, cache_dir)
    row = {"part": os.path.basename(part), "n_nominal": prep.n_grasps,
           "nominal_s": time.perf_counter() - t0, "nominal_backend": nominal.backend,
           "n_nominal_success": int(nominal.result.counts["success"]), "trials": trials,
           "rank_top": rank_top, "sim_seconds": config.sim.nstep * config.sim.timestep_s}
    runs = [("warp", backend)] + ([("auto", "auto")] if backend == "cuda" else [])
    codes = {}
    for key, be in runs + [("mujoco", "mujoco")]:
        cfg = dataclasses.replace(config, sim=dataclasses.replace(config.sim, backend=be))
        rk = rank(prep, nominal, cfg, cache_dir)
        sc = rk.scores
        row["n_ranked"] = len(sc)
        row[f"{key}_s"] = rk.wall_s
        row[f"{key}_backend"] = None if rk.validation is None else rk.validation.backend
        row[f"{key}_n_robust"] = int(np.count_nonzero(sc.p_lower >= 0.9))
        row[f"{key}_best"] = int(sc.grasp[sc.order[0]]) if len(sc) else None
        codes[key] = None if rk.validation is None else rk.validation.result.code
    row["n_trials"] = row["n_ranked"] * trials
    row["ratio"] = row["mujoco_s"] / row["warp_s"] if row["warp_s"] > 0 else None
    if codes["warp"] is not None:
        row["trial_verdicts_equal"] = float(np.mean(codes["warp"] == codes["mujoco"]))
    return row


def _part_rule_rows(doc, out_dir, entry, part, prepared, backend, lift_s, cache_dir,
                    rule_combinations, mujoco_combinations) -> None:
    """A part's :func:`rule_rows` into ``entry["end_to_end_rules"]``, saved after each row."""
    n = rule_combinations if rule_combinations is not None else (None if doc["gpu"] else 256)
    if n == 0:
        return
    entry["end_to_end_rules"] = {}

    def on_row(key, row):
        entry["end_to_end_rules"][key] = row
        print("bench:", entry["part"], "rules", key, json.dumps(row), flush=True)
        _save(doc, out_dir)

    # where the rows run on Warp, also MuJoCo C with the same rules (without a GPU `auto` is
    # MuJoCo C already)
    on_mujoco = backend == "mujoco" or (backend == "auto" and not doc["gpu"])
    rule_rows(part, prepared, backend, lift_s, cache_dir, n,
              0 if on_mujoco else mujoco_combinations, on_row)


def compare_end_to_end(part, prepared, runs, lift_s, cache_dir, max_combinations,
                       agree_key="verdicts_equal_to_first", on_row=None):
    """The same grasps end to end once per run, side by side; every row after the first gets
    ``agree_key``: the share of its verdicts equal to the first run's.

    ``runs``: (key, SimParams keyword arguments). ``prepared``: the part's
    :func:`prepare_part` result. ``on_row(key, row)`` after each run. Returns {key: row}."""
    rows, first = {}, None
    for key, sim_kw in runs:
        config = Config(sim=SimParams(lift_s=lift_s, **sim_kw))
        rows[key], code = end_to_end(part, config, cache_dir, max_combinations, prepared)
        if first is None:
            first = code
        else:
            rows[key][agree_key] = float(np.mean(code == first))
        if on_row is not None:
            on_row(key, rows[key])
    return rows


def _end_to_end_rows(doc, out_dir, part, prepared, backend, lift_s, cache_dir,
                     max_combinations):
    """End to end on the Warp backend (failed worlds parked), on a GPU as ``auto`` runs it and
    in deterministic mode, on MuJoCo C (all cores, decided worlds dropped from the rollout),
    then on the Warp backend with every world simulated to the end: side by side in one run,
    with how many verdicts agree with the first. ``prepared`` is the part's plan and
    decomposition from the throughput rows (the scene is rebuilt for the lift)."""
    runs = [("end_to_end", {"backend": backend})]
    if backend == "cuda":  # as `auto` runs it there, and its GPU path: the tail on MuJoCo C
        runs += [("end_to_end_auto", {"backend": "auto"}),
                 ("end_to_end_gpu_tail", {"backend": "auto", "gpu_min_worlds": 0}),
                 # the price of reproducible GPU verdicts (on a CPU they are anyway)
                 ("end_to_end_deterministic", {"backend": backend, "deterministic": True})]
    # the slowest last, so that a run cut short keeps the others
    runs += [("end_to_end_mujoco", {"backend": "mujoco"}),
             ("end_to_end_keep_failed", {"backend": backend, "retire_failed": False})]

    def on_row(key, row):
        doc[key] = row
        print("bench:", key, json.dumps(row), flush=True)
        _save(doc, out_dir)

    compare_end_to_end(part, prepared, runs, lift_s, cache_dir, max_combinations,
                       "verdicts_equal_to_end_to_end", on_row)


_RULE_HOWS = (("early", "early success rule (the default)"),
              ("mujoco", "MuJoCo C, early success rule"),
              ("full_lift", "--full-lift"))


def _rules_markdown(doc) -> list:
    """bench.md's table of every part's ``end_to_end_rules`` rows (empty if none)."""
    rows = [(p["part"], how, p["end_to_end_rules"][key]) for p in doc["parts"]
            for key, how in _RULE_HOWS if key in p.get("end_to_end_rules", {})]
    if not rows:
        return []
    lines = ["", "End to end with and without the early success rule, decomposition cached, "
                 "kernels compiled (verdicts and early successes failing: against the early "
                 "rule's, on the same grasps):", "",
             "| part | how | backend | grasps | sim s | wall s | grasps/s | successes | "
             "verdicts equal | early successes failing | early rule's grasps/s over this |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for part, how, r in rows:
        eq = r.get("verdicts_equal_to_early")
        ratio = r.get("early_grasps_per_s_over_this")
        lines.append(f"| {part} | {how} | {r['backend']} | {r['n_combinations']} | "
                     f"{r['sim_seconds']:g} | {r['wall_s']:.2f} | {r['grasps_per_s']:.3g} | "
                     f"{r['n_success']} | {'' if eq is None else f'{100 * eq:.2f} %'} | "
                     f"{r.get('early_successes_failing', '')} | "
                     f"{'' if ratio is None else f'{ratio:.2f}'} |")
    return lines


def _save(doc, out_dir):
    """Write bench.json and bench.md (again after every measurement)."""
    write_atomic(os.path.join(out_dir, "bench.json"), json.dumps(doc, indent=1))
    write_atomic(os.path.join(out_dir, "bench.md"), to_markdown(doc))


def to_markdown(doc) -> str:
    v = doc["versions"]
    lines = [f"CPU: {doc['cpu']} ({doc['cpu_cores']} cores); GPU: {doc['gpu'] or 'none'}; "
             f"warp {v.get('warp-lang')}, mujoco {v.get('mujoco')}, mujoco-warp "
             f"{v.get('mujoco-warp')}, Python {v.get('python')}; timestep {doc['timestep_s']} s; "
             f"combinations/s = world-steps/s / {doc.get('lift_steps', '?')} steps of a "
             f"{doc.get('lift_s_default', '?')} s lift",
             "", "| part | pieces | nworld | Warp world-steps/s | MuJoCo C world-steps/s | ratio | "
                 "Warp combinations/s | MuJoCo C combinations/s | capture s | "
                 "array bytes/world (free-memory drop) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    # bytes/world: the batch's device arrays divided by nworld (exact); the GPU's free-memory
    # drop per world, where measured, follows in brackets (it moves in pool granularity).
    for p in doc["parts"]:
        for r in p["throughput"]:
            bpw, abw = r.get("device_bytes_per_world"), r.get("array_bytes_per_world")
            mem = "-" if abw is None else f"{abw:.0f}"
            if bpw is not None:
                mem += f" ({bpw:.0f})"
            lines.append(f"| {p['part']} | {p['n_pieces']} | {r['nworld']} | "
                         f"{r.get('warp_world_steps_per_s', float('nan')):.3g} | "
                         f"{r.get('mujoco_world_steps_per_s', float('nan')):.3g} | "
                         f"{r.get('ratio', float('nan')):.2f} | "
                         f"{r.get('warp_combinations_per_s', float('nan')):.3g} | "
                         f"{r.get('mujoco_combinations_per_s', float('nan')):.3g} | "
                         f"{r.get('warp_capture_s', float('nan')):.2f} | "
                         f"{mem} |")
    for key, how in (("end_to_end", "failed worlds parked (the default)"),
                     ("end_to_end_keep_failed", "every world simulated to the end"),
                     ("end_to_end_mujoco", "MuJoCo C, decided worlds dropped"),
                     ("end_to_end_auto", "--backend auto (the default)"),
                     ("end_to_end_gpu_tail", "--backend auto --gpu-min-worlds 0 (GPU, then "
                                             "the tail on MuJoCo C)"),
                     ("end_to_end_deterministic", "--deterministic, failed worlds parked")):
        e = doc.get(key)
        if e is None:
            continue
        agree = e.get("verdicts_equal_to_end_to_end")
        cold = e.get("decompose_cold_s")
        lines += ["", f"End to end, {e['part']}, {how}: {e['n_combinations']} combinations x "
                      f"{e['sim_seconds']:g} s simulated on {e['device']}: {e['wall_s']:.2f} s "
                      f"wall for the validation, decomposition cached (+ {e['plan_s']:.2f} s "
                      "planning; CoACD " + ("not timed when the cache entry was made"
                                            if cold is None else f"{cold:.1f} s when the cache "
                                            "entry was made") +
                      f", from the cache {e.get('decompose_cached_s') or 0:.3f} s) "
                      "(" + ("" if e.get("grasps_per_s") is None else
                             f"{e['grasps_per_s']:.3g} grasps/s; ") +
                      f"{e['n_success']} success{'' if e['n_success'] == 1 else 'es'}" +
                      ("" if agree is None else f"; verdicts equal to the default run: "
                                                f"{100 * agree:.1f} %") + "); stages: " +
                  ", ".join(f"{k} {x:.2f}" for k, x in e["stages_s"].items())]
    r = doc.get("ranking")
    if r is not None:
        lines += ["", f"Ranking, {r['part']}: the {r['n_ranked']} best of {r['n_nominal_success']} "
                      f"nominal successes (of {r['n_nominal']} validated on "
                      f"{r['nominal_backend']} in {r['nominal_s']:.2f} s) x {r['trials']} trials "
                      f"= {r['n_trials']} lifts of {r['sim_seconds']:g} s: "
                      + ", ".join(f"{r[k + '_backend']} {r[k + '_s']:.2f} s" for k in
                                  ("warp", "auto", "mujoco") if k + "_s" in r)
                      + ("" if r["ratio"] is None else f"; MuJoCo C / Warp {r['ratio']:.2f}")
                      + ("" if "trial_verdicts_equal" not in r else
                         f"; trial verdicts equal {100 * r['trial_verdicts_equal']:.1f} %")]
    lines += _rules_markdown(doc)
    lines += ["", "| part | plan s | quadruples s | quadruples | combos/s |",
              "|---|---|---|---|---|"]
    for r in doc["planning"]:
        lines.append(f"| {r['part']} | {r['plan_s']:.3f} | {r['quadruples_s']:.3f} | "
                     f"{r['n_quadruples']} | {r['combos_per_s']:.3g} |")
    return "\n".join(lines) + "\n"
