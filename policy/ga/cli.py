"""``mavrace tune ga``: tune a racer's per-section vel / acc / dist with the genetic algorithm.

    mavrace tune ga --course figure8 [--max-evaluations 2500] [--population 25]
        [--workers 2 | --backend ray [--ray-address ADDR]] [--checkpoint F [--resume]]
        [--json F] [--plot F.png] [--params-out F.params] [--validate-seeds 10]

Prints one line per generation; at the end, the result table, and (``--validate-seeds``)
the winner and the untuned racer flown in full on other seeds. ``--params-out`` writes the
winner as a parameter file for ``mavrace param load`` or ``mavrace-autopilot --params``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from policy.ga.core import GaConfig
from policy.ga.tune import TuneConfig, TuneError, gene_params, tune


def _nav_id(text: str) -> int:
    """``--nav``: a NAV_RACER id, or a registered racer's name."""
    from autopilot.navigator.base import REGISTRY
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return REGISTRY.id_of(text)
    except KeyError as e:
        raise argparse.ArgumentTypeError(str(e).strip("'\"")) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mavrace tune ga", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--course", default="figure8", help="course name or file")
    p.add_argument("--airframe", default="racer5")
    p.add_argument("--nav", type=_nav_id, default=0,
                   help="the racer tuned: a NAV_RACER id or name (0 / waypoint, 3 / vision)")
    p.add_argument("--generations", type=int, default=1000)
    p.add_argument("--max-evaluations", type=int, default=2500, help="races, all seeds")
    p.add_argument("--population", type=int, default=25)
    p.add_argument("--parents", type=int, default=4)
    p.add_argument("--mutations", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds-per-gene", type=int, default=3,
                   help="races per gene on seeds SEED.., the worst counts (default 3)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--backend", choices=("process", "ray"), default="process")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (ray only)")
    p.add_argument("--checkpoint", type=Path, default=None)
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint")
    p.add_argument("--json", type=Path, default=None, help="write the report here")
    p.add_argument("--plot", type=Path, default=None, help="best race time per generation")
    p.add_argument("--params-out", type=Path, default=None,
                   help="the winner as a NAME VALUE parameter file")
    p.add_argument("--validate-seeds", type=int, default=0,
                   help="fly the winner and the untuned racer on seeds 100..99+N")
    return p


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def progress_bar(done: int, total: int, elapsed_s: float, width: int = 20) -> str:
    """``[#######-------------] 875/2500 races, 6.1 min, ~11.3 min left``: the race budget
    spent, and the time left at the rate so far."""
    frac = min(max(done / total, 0.0), 1.0) if total > 0 else 1.0
    n = int(round(frac * width))
    left = f", ~{elapsed_s * (total - done) / done / 60:.1f} min left" \
        if 0 < done < total else ""
    return f"[{'#' * n}{'-' * (width - n)}] {done}/{total} races, {elapsed_s / 60:.1f} min{left}"


def validate(course: str, airframe: str, nav: int, params: dict, seeds: int,
             workers: int) -> dict:
    from autopilot.evaluate import run_one
    out = {}
    first = 100  # seeds the tuning never saw
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for label, ov in (("untuned", {}), ("tuned", params)):
            rows = list(pool.map(run_one, [course] * seeds, range(first, first + seeds),
                                 [airframe] * seeds, [nav] * seeds, [ov] * seeds))
            ok = [r for r in rows if r["completed"] and not r["collisions"]]
            out[label] = {"clean": len(ok), "runs": seeds,
                          "mean_race_s": statistics.mean(r["race_time_s"] for r in ok)
                          if ok else None}
    return out


def plot_history(history: list[dict], path: Path, course: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    xs = [h["evaluations"] for h in history if h["best_s"] < 1000]
    ys = [h["best_s"] for h in history if h["best_s"] < 1000]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(xs, ys, marker=".", lw=1.5)
    ax.set_xlabel("race evaluations")
    ax.set_ylabel("best race time (s)")
    ax.set_title(f"GA on {course}: best clean race so far")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        from missions.course import CourseError, load_course
        try:
            course = load_course(args.course)
        except CourseError as e:
            raise TuneError(str(e)) from None
        cfg = TuneConfig(course=args.course, airframe=args.airframe, nav=args.nav,
                         generations=args.generations, max_evaluations=args.max_evaluations,
                         seed=args.seed, seeds_per_gene=args.seeds_per_gene,
                         workers=args.workers, backend=args.backend,
                         ray_address=args.ray_address,
                         ga=GaConfig(args.population, args.parents, args.mutations))
        n = len(course.gates)
        print(f"GA on {course.name}: {n} sections, {3 * n} parameters, population "
              f"{cfg.ga.population}, {cfg.ga.parents} parents, {cfg.ga.mutations} mutations, "
              f"at most {cfg.max_evaluations} races ({cfg.backend}, {cfg.workers} workers)",
              flush=True)

        def show(row: dict) -> None:
            best = _fmt(row["best_s"] if row["best_s"] < 1000 else None)
            print(f"gen {row['generation']:4d}  best {best:>6} s  generation best "
                  f"{_fmt(row['gen_best_s'] if row['gen_best_s'] < 1000 else None):>6} s  "
                  f"clean {row['clean']:2d}/{cfg.ga.population}  "
                  + progress_bar(row["evaluations"], cfg.max_evaluations, row["wall_s"]),
                  flush=True)

        report = tune(cfg, args.checkpoint, args.resume, on_generation=show)
    except (TuneError, ValueError) as e:
        print(f"mavrace tune ga: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mavrace tune ga: interrupted (resume with --checkpoint F --resume)",
              file=sys.stderr)
        return 130
    if args.validate_seeds and report["best_gene"]:
        report["validation"] = validate(args.course, args.airframe, args.nav,
                                        report["best_params"], args.validate_seeds,
                                        args.workers)
    ib, fb = report["initial_best_s"], report["final_best_s"]
    cut = (1 - fb / ib) * 100 if fb and ib and ib < 1000 else None
    print()
    print("| course | races | generations | best initial gene (s) | GA best (s) | cut |")
    print("|---|---|---|---|---|---|")
    print(f"| {report['course']} | {report['evaluations']} | {report['generations']} | "
          f"{_fmt(ib if ib and ib < 1000 else None)} | {_fmt(fb)} | "
          f"{'-' if cut is None else f'{cut:.0f} %'} |")
    for label, v in report.get("validation", {}).items():
        print(f"{label}: {v['clean']}/{v['runs']} clean races on seeds 100-{99 + v['runs']}, mean "
              f"race time {_fmt(v['mean_race_s'])} s")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    if args.params_out and report["best_gene"]:
        from autopilot.paramfile import save_param_file
        save_param_file(args.params_out, gene_params(report["best_gene"]),
                        header=f"GA winner for {report['course']}: "
                               f"{_fmt(fb)} s (mavrace tune ga)")
    if args.plot and report["history"]:
        plot_history(report["history"], args.plot, report["course"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
