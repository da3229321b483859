"""The genetic algorithm (policy/ga): the pure core, the parameter mapping, and a tiny tuning
run on real in-process races with checkpoint and resume, and the same run on a local Ray
instance against the process pool."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from autopilot.navigator.waypoint_racer import SectionParams, WaypointRacer
from autopilot.params import ParamStore
from conftest import REPO
from policy.ga.core import GaConfig, fitness_of, next_generation, random_genes
from policy.ga.tune import TuneConfig, gene_params, tune


def test_random_genes_lie_in_the_rescaled_ranges():
    cfg = GaConfig()
    g = random_genes(cfg, 6, 500, np.random.default_rng(0))
    assert g.shape == (500, 18)
    lo, hi = cfg.bounds(6)
    assert np.all(g >= lo) and np.all(g <= hi)
    # vel, acc, dist interleaved per section; their range ratios are the seeds'
    assert lo[0] == 2.0 and hi[0] == pytest.approx(13.3)
    assert hi[1] / lo[1] == pytest.approx(100 / 30, rel=0.01)
    assert hi[2] / lo[2] == pytest.approx(32 / 2)


def test_next_generation_keeps_the_best_parents_and_mutates_children():
    cfg = GaConfig(population=10, parents=4, mutations=2)
    rng = np.random.default_rng(1)
    genes = random_genes(cfg, 5, 10, rng)
    fitness = np.arange(10, 0, -1.0)  # the last gene is the best
    nxt = next_generation(cfg, genes, fitness, rng)
    assert nxt.shape == genes.shape
    np.testing.assert_array_equal(nxt[:4], genes[[9, 8, 7, 6]])  # elitism, best first
    lo, hi = cfg.bounds(5)
    parents = genes[[9, 8, 7, 6]]
    for child in nxt[4:]:
        assert np.all(child >= lo) and np.all(child <= hi)
        # every parameter comes from a parent except at most `mutations` of them
        from_parent = np.any(np.isclose(child[None, :], parents), axis=0)
        assert (~from_parent).sum() <= cfg.mutations
    # same RNG state, same generation
    a = next_generation(cfg, genes, fitness, np.random.default_rng(5))
    b = next_generation(cfg, genes, fitness, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)


def test_config_is_validated():
    with pytest.raises(ValueError, match="parents"):
        GaConfig(population=4, parents=4)
    with pytest.raises(ValueError, match="vel_range"):
        GaConfig(vel_range=(5.0, 2.0))


def test_fitness_ranks_clean_races_by_time_and_failures_by_progress():
    clean = fitness_of({"completed": True, "collisions": 0, "race_time_s": 12.5,
                        "gates_passed": 6}, 6)
    crashed = fitness_of({"completed": True, "collisions": 1, "race_time_s": 9.0,
                          "gates_passed": 6}, 6)
    short = fitness_of({"completed": False, "collisions": 0, "race_time_s": None,
                        "gates_passed": 2}, 6)
    assert clean == 12.5 and clean < crashed < short


def test_gene_becomes_parameters_the_racer_reads_back():
    gene = np.array([9.0, 8.0, 0.3, 6.0, 5.0, 1.2])
    values = gene_params(gene)
    assert values == {"RACE_S00_VEL": 9.0, "RACE_S00_ACC": 8.0, "RACE_S00_RAD": 0.3,
                      "RACE_S01_VEL": 6.0, "RACE_S01_ACC": 5.0, "RACE_S01_RAD": 1.2}
    params = ParamStore(values)
    secs = WaypointRacer().sections(3, params)
    assert secs[0] == SectionParams(9.0, 8.0, 0.3)
    assert secs[1] == SectionParams(6.0, 5.0, 1.2)
    # a section left at 0 falls back to the racer-wide defaults
    assert secs[2] == SectionParams.from_params(ParamStore())


def test_tiny_tuning_run_resumes_exactly(tmp_path):
    """Two generations of two genes on circle4 in one go, and the same as one generation
    then a resume from the checkpoint: identical history and winner."""
    cfg = TuneConfig(course="circle4", generations=2, max_evaluations=4, workers=2,
                     seeds_per_gene=1,
                     ga=GaConfig(population=2, parents=1, mutations=2))
    full = tune(cfg)
    assert full["evaluations"] == 4 and full["generations"] == 2
    ckpt = tmp_path / "ga.json"
    first = tune(TuneConfig(**{**cfg.__dict__, "generations": 1}), checkpoint=ckpt)
    assert first["generations"] == 1 and ckpt.exists()
    resumed = tune(cfg, checkpoint=ckpt, resume=True)
    strip = lambda h: [{k: v for k, v in r.items() if k != "wall_s"} for r in h]  # noqa: E731
    assert strip(resumed["history"]) == strip(full["history"])
    assert resumed["best_gene"] == full["best_gene"]
    # the best time never gets worse from one generation to the next
    bests = [h["best_s"] for h in full["history"]]
    assert bests == sorted(bests, reverse=True)


def test_cli_reports_bad_input_without_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "policy.ga.cli", "--course", "nowhere"],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "nowhere" in r.stderr
    r = subprocess.run([sys.executable, "-m", "policy.ga.cli", "--course", "circle4",
                        "--resume", "--checkpoint", str(tmp_path / "none.json")],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no checkpoint" in r.stderr
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"version": 1, "course": "s5"}))
    r = subprocess.run([sys.executable, "-m", "policy.ga.cli", "--course", "circle4",
                        "--resume", "--checkpoint", str(bad)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "circle4" in r.stderr and "Traceback" not in r.stderr


def test_mavrace_tune_forwards_to_the_ga():
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "tune", "ga", "--course", "nowhere"],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "nowhere" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "tune", "pso"],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "'ga'" in r.stderr


def test_ray_and_the_process_pool_give_the_same_result():
    """The same small GA, same seed, on a local Ray instance and on the process pool: the
    same races in the same order, the same history and the same winner."""
    base = dict(course="circle4", generations=2, max_evaluations=4, seeds_per_gene=1,
                ga=GaConfig(population=2, parents=1, mutations=2))
    pool = tune(TuneConfig(**base, workers=2))
    ray_run = tune(TuneConfig(**base, backend="ray"))
    strip = lambda h: [{k: v for k, v in r.items() if k != "wall_s"} for r in h]  # noqa: E731
    assert ray_run["evaluations"] == pool["evaluations"] == 4
    assert strip(ray_run["history"]) == strip(pool["history"])
    assert ray_run["best_gene"] == pool["best_gene"]
    assert ray_run["final_best_s"] == pool["final_best_s"]


def test_progress_bar_and_a_tiny_cli_run(tmp_path):
    from policy.ga.cli import progress_bar
    assert progress_bar(0, 2500, 0.0) == "[--------------------] 0/2500 races, 0.0 min"
    assert progress_bar(1250, 2500, 600.0) == \
        "[##########----------] 1250/2500 races, 10.0 min, ~10.0 min left"
    assert progress_bar(2500, 2500, 1200.0).startswith("[" + "#" * 20 + "] 2500/2500")
    report = tmp_path / "ga.json"
    r = subprocess.run([sys.executable, "-m", "policy.ga.cli", "--course", "circle4",
                        "--population", "2", "--parents", "1", "--generations", "2",
                        "--max-evaluations", "4", "--seeds-per-gene", "1", "--json",
                        str(report)], cwd=REPO, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("gen ")]
    assert len(lines) == 2 and "] 2/4 races" in lines[0] and "] 4/4 races" in lines[1]
    out = json.loads(report.read_text())
    assert {"initial_best_s", "final_best_s", "evaluations", "generations"} <= out.keys()
    assert out["evaluations"] == 4 and out["generations"] == 2
