"""Tuning a racer with the genetic algorithm: each gene one race in the in-process runner.

A race stops as soon as it cannot beat the best time so far (seed 000: "terminated when the
travel time exceeds the shortest travel time"), as soon as it collides, and at its finish
line (no landing). A gene is flown on ``seeds_per_gene`` simulator seeds (the same for every
gene: its fitness is a function of the gene alone) and scores its worst race: on one seed
the GA finds genes that clip a gate frame under other sensor noise (figure8: a winner on
seed 0 was clean on 4 of 10 other seeds). The winner is then validated on other seeds.

Backends: ``process`` (default), a local :class:`concurrent.futures.ProcessPoolExecutor`;
``ray``, one Ray task per race on a local Ray instance or on a cluster at ``ray_address``, for
users who outgrow one machine (Ray is optional: ``pip install ray``).

Checkpoints (JSON, written atomically after every generation) hold the generation, the genes
and their fitness, the history and the RNG state; ``resume`` continues from one exactly.
"""
from __future__ import annotations

import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from autopilot.paramfile import atomic_write
from policy.ga.core import GaConfig, fitness_of, next_generation, random_genes

CHECKPOINT_VERSION = 1


class TuneError(ValueError):
    """A tuning run cannot start or resume (bad course, checkpoint, backend)."""


@dataclass(frozen=True)
class TuneConfig:
    course: str = "figure8"
    airframe: str = "racer5"
    nav: int = 0  # NAV_RACER of the racer tuned (0 waypoint, 3 vision)
    generations: int = 100
    max_evaluations: int = 2500
    seed: int = 0  # first simulator seed of every gene's races; the GA's RNG seed too
    seeds_per_gene: int = 3  # races per gene, seeds seed .. seed + k - 1; worst one counts
    workers: int = 2
    backend: str = "process"  # or "ray"
    ray_address: str | None = None
    ga: GaConfig = field(default_factory=GaConfig)


def gene_params(gene: np.ndarray) -> dict[str, float]:
    """The autopilot parameters that make the waypoint racer fly ``gene`` (RACE_Sxx_*)."""
    from autopilot.navigator.waypoint_racer import MAX_SECTIONS, SectionParams
    g = np.asarray(gene, float).reshape(-1, 3)
    if len(g) > MAX_SECTIONS:
        raise TuneError(f"{len(g)} sections: the racer has parameters for {MAX_SECTIONS}")
    out: dict[str, float] = {}
    for i, (vel, acc, dist) in enumerate(g):
        out.update(SectionParams(float(vel), float(acc), float(dist)).to_params(i))
    return out


def race_gene(course: str, airframe: str, nav: int, gene: list[float], seeds: list[int],
              limit_s: float | None) -> dict:
    """Fly ``gene`` on each seed in turn, stopping a race past ``limit_s`` of race time, at a
    collision, or at the finish; the first failure ends the gene. Its fitness is its worst
    race's. Runs in a worker process."""
    worst = None
    for seed in seeds:
        r = _race_once(course, airframe, nav, gene, seed, limit_s)
        if worst is None or r["fitness"] > worst["fitness"]:
            worst = r
        if r["fitness"] >= 1000.0:
            break
    worst["races"] = seeds.index(seed) + 1
    return worst


def _race_once(course: str, airframe: str, nav: int, gene: list[float], seed: int,
               limit_s: float | None) -> dict:
    from autopilot.control.airframes import airframe_params
    from autopilot.params import ParamStore
    from autopilot.runner import fly_race
    from missions.course import load_course
    from sitl.airframe import load_airframe
    params = ParamStore(airframe_params(airframe))
    params.set("NAV_RACER", nav)
    for name, value in gene_params(np.asarray(gene)).items():
        params.set(name, value)

    def stop(r) -> bool:
        ref = r.sim.referee
        if ref.start_us is None:
            return False
        res = ref.result()
        if res.finished or res.collisions:
            return True
        return limit_s is not None and (r.sim.time_us - ref.start_us) * 1e-6 > limit_s

    c = load_course(course)
    t0 = time.perf_counter()
    out = fly_race(c, load_airframe(airframe), seed=seed, params=params, max_sim_s=200.0,
                   runner_hook=stop)
    res = out.result
    return {"fitness": fitness_of(res, res["gates_total"]), "completed": res["completed"],
            "collisions": res["collisions"], "gates_passed": res["gates_passed"],
            "race_time_s": res["race_time_s"], "wall_s": time.perf_counter() - t0}


class _ProcessBackend:
    def __init__(self, workers: int):
        self.pool = ProcessPoolExecutor(max_workers=workers)

    def map(self, args: list[tuple]) -> list[dict]:
        return list(self.pool.map(race_gene, *zip(*args)))

    def close(self) -> None:
        self.pool.shutdown(cancel_futures=True)


class _RayBackend:
    def __init__(self, address: str | None):
        try:
            import ray
        except ImportError:
            raise TuneError("--backend ray needs Ray: pip install ray") from None
        self.ray = ray
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
        self.task = ray.remote(race_gene)

    def map(self, args: list[tuple]) -> list[dict]:
        return self.ray.get([self.task.remote(*a) for a in args])

    def close(self) -> None:
        self.ray.shutdown()


def make_backend(cfg: TuneConfig):
    if cfg.backend == "process":
        return _ProcessBackend(cfg.workers)
    if cfg.backend == "ray":
        return _RayBackend(cfg.ray_address)
    raise TuneError(f"unknown backend {cfg.backend!r} (process or ray)")


def _save(path: Path, state: dict) -> None:
    atomic_write(path, json.dumps(state, indent=1).encode())


def _load(path: Path, cfg: TuneConfig) -> dict:
    try:
        state = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise TuneError(f"{path}: cannot resume ({e})") from None
    if state.get("version") != CHECKPOINT_VERSION or state.get("course") != cfg.course:
        raise TuneError(f"{path}: a checkpoint of version {state.get('version')} for course "
                        f"{state.get('course')!r}, not {CHECKPOINT_VERSION} / {cfg.course!r}")
    return state


def tune(cfg: TuneConfig, checkpoint: Path | None = None, resume: bool = False,
         on_generation: Callable[[dict], None] | None = None) -> dict:
    """Run the GA; returns the report (``initial_best_s``, ``final_best_s``,
    ``evaluations``, ``generations``, ``history``, ``best_gene``, ``best_params``)."""
    from missions.course import load_course
    n = len(load_course(cfg.course).gates)
    rng = np.random.default_rng(cfg.seed)
    if resume:
        if checkpoint is None or not Path(checkpoint).exists():
            raise TuneError(f"--resume: no checkpoint at {checkpoint}")
        st = _load(checkpoint, cfg)
        rng.bit_generator.state = st["rng"]
        genes = np.array(st["genes"])
        history, evaluations, gen0 = st["history"], st["evaluations"], st["generation"]
        best = st["best"]
    else:
        genes = random_genes(cfg.ga, n, cfg.ga.population, rng)
        history, evaluations, gen0, best = [], 0, 0, {"fitness": math.inf, "gene": None}
    backend = make_backend(cfg)
    t0 = time.perf_counter() - (history[-1]["wall_s"] if history else 0.0)
    try:
        for gen in range(gen0, cfg.generations):
            if evaluations + len(genes) * cfg.seeds_per_gene > cfg.max_evaluations:
                break
            limit = best["fitness"] if math.isfinite(best["fitness"]) and \
                best["fitness"] < 1000 else None
            seeds = list(range(cfg.seed, cfg.seed + cfg.seeds_per_gene))
            results = backend.map([(cfg.course, cfg.airframe, cfg.nav, list(map(float, g)),
                                    seeds, limit) for g in genes])
            evaluations += sum(r["races"] for r in results)
            fit = np.array([r["fitness"] for r in results])
            i = int(np.argmin(fit))
            if fit[i] < best["fitness"]:
                best = {"fitness": float(fit[i]), "gene": list(map(float, genes[i]))}
            row = {"generation": gen, "best_s": best["fitness"], "gen_best_s": float(fit[i]),
                   "clean": int(sum(r["completed"] and not r["collisions"] for r in results)),
                   "evaluations": evaluations, "wall_s": time.perf_counter() - t0}
            history.append(row)
            genes = next_generation(cfg.ga, genes, fit, rng)
            if checkpoint is not None:
                _save(checkpoint, {"version": CHECKPOINT_VERSION, "course": cfg.course,
                                   "config": _jsonable(cfg), "generation": gen + 1,
                                   "genes": genes.tolist(), "history": history,
                                   "evaluations": evaluations, "best": best,
                                   "rng": rng.bit_generator.state})
            if on_generation is not None:
                on_generation(row)
    finally:
        backend.close()
    finite = [h["gen_best_s"] for h in history if h["gen_best_s"] < 1000]
    return {"course": cfg.course, "airframe": cfg.airframe, "navigator": cfg.nav,
            "seed": cfg.seed, "config": _jsonable(cfg),
            "initial_best_s": history[0]["gen_best_s"] if history else None,
            "initial_best_clean": bool(history and history[0]["gen_best_s"] < 1000),
            "final_best_s": best["fitness"] if best["fitness"] < 1000 else None,
            "best_finite_s": min(finite) if finite else None,
            "evaluations": evaluations, "generations": len(history), "history": history,
            "best_gene": best["gene"],
            "best_params": gene_params(np.array(best["gene"])) if best["gene"] else {},
            "wall_s": history[-1]["wall_s"] if history else 0.0}


def _jsonable(cfg: TuneConfig) -> dict:
    d = asdict(cfg)
    d["ga"] = asdict(cfg.ga)
    return d
