"""The genetic algorithm of seeds 000 and 001, as a pure core.

A gene is the 3n racing parameters of a course of n gates: for each section (the leg flown to
gate i) its maximum velocity, maximum acceleration and acceptance distance (seed 000, Eq. 5):

    minimise  T(w_vel^1, w_acc^1, w_dist^1, ..., w_vel^n, w_acc^n, w_dist^n)

where T is the race time of one race flown with those parameters. A generation of
``population`` genes is evaluated; the ``parents`` best survive unchanged (elitism), and the
rest of the next generation are children of two parents drawn from them, each parameter taken
from either parent (uniform crossover), with ``mutations`` parameters of each child redrawn
uniformly in their range (seed 000 section 3.3: 4 parents, 2 mutations; seed 001 Table III:
population 25, 30 for the harder track). The initial genes are uniform in the ranges.

Ranges. The seeds drew vel from 30-200, acc from 30-100 and dist from 2-32 (AirSim's units
for a much larger, faster simulated drone). Here each range keeps the seeds' ratio of
largest to smallest and is scaled so its top is what the racer5 airframe can use: vel
2-13.3 m/s (ratio 6.7), acc 3.6-12 m/s^2 (ratio 3.3; 12 m/s^2 horizontal is a 51 deg tilt,
under MPC_TILTMAX_AIR), dist 0.1-1.6 m (ratio 16; a gate's half-width is 0.75 m).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

VEL_RANGE = (2.0, 13.3)
ACC_RANGE = (3.6, 12.0)
DIST_RANGE = (0.1, 1.6)


@dataclass(frozen=True)
class GaConfig:
    population: int = 25
    parents: int = 4
    mutations: int = 2  # parameters redrawn in each child
    vel_range: tuple[float, float] = VEL_RANGE
    acc_range: tuple[float, float] = ACC_RANGE
    dist_range: tuple[float, float] = DIST_RANGE

    def __post_init__(self):
        if self.population < 2 or not 1 <= self.parents < self.population:
            raise ValueError(f"population {self.population} / parents {self.parents}: need "
                             f"1 <= parents < population")
        if self.mutations < 0:
            raise ValueError("mutations must be >= 0")
        for name in ("vel_range", "acc_range", "dist_range"):
            lo, hi = getattr(self, name)
            if not 0 <= lo < hi:
                raise ValueError(f"{name} must be 0 <= low < high, got {(lo, hi)}")

    def bounds(self, n_sections: int) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds (3n,), laid out vel, acc, dist per section."""
        lo = np.tile([self.vel_range[0], self.acc_range[0], self.dist_range[0]], n_sections)
        hi = np.tile([self.vel_range[1], self.acc_range[1], self.dist_range[1]], n_sections)
        return lo, hi


def random_genes(cfg: GaConfig, n_sections: int, count: int,
                 rng: np.random.Generator) -> np.ndarray:
    """(count, 3n) genes uniform in the ranges."""
    lo, hi = cfg.bounds(n_sections)
    return rng.uniform(lo, hi, size=(count, lo.size))


def next_generation(cfg: GaConfig, genes: np.ndarray, fitness: np.ndarray,
                    rng: np.random.Generator) -> np.ndarray:
    """The next generation from the evaluated one (lower fitness is better): the best
    ``parents`` kept, the rest their mutated children."""
    genes = np.asarray(genes, float)
    order = np.argsort(np.asarray(fitness, float), kind="stable")
    parents = genes[order[:cfg.parents]]
    lo, hi = cfg.bounds(genes.shape[1] // 3)
    children = []
    for _ in range(cfg.population - cfg.parents):
        a, b = rng.choice(len(parents), size=2, replace=len(parents) < 2)
        mask = rng.random(genes.shape[1]) < 0.5
        child = np.where(mask, parents[a], parents[b])
        for j in rng.choice(genes.shape[1], size=min(cfg.mutations, genes.shape[1]),
                            replace=False):
            child[j] = rng.uniform(lo[j], hi[j])
        children.append(child)
    return np.vstack([parents] + children) if children else parents.copy()


def fitness_of(result: dict, gates_total: int) -> float:
    """What the GA minimises: the race time of a clean race (every gate, no collision);
    otherwise 1000 s less 10 s per gate passed, so that a gene that gets further ranks
    higher among the failures. A race stopped early (it could not beat the best) counts its
    elapsed time plus the same penalty for the gates it had left."""
    if result.get("completed") and result.get("collisions", 0) == 0:
        return float(result["race_time_s"])
    return 1000.0 - 10.0 * min(int(result.get("gates_passed", 0)), gates_total)
