"""``outrider experiment NAME``: run one of the paper's experiments (gcs/experiments)."""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from gcs.cli import options
from gcs.clock import WallClock
from missions import experiment_names, experiment_path
from planners.errors import ValidationError


@dataclass(frozen=True)
class ExperimentCmdConfig:
    name: str  # a shipped experiment's name or a TOML file
    trials: int | None = None  # None: the file's
    workers: int = 1
    dask: str | None = None
    out: Path | None = None  # None: runs/experiment-<the experiment's name>
    fresh: bool = False
    plots: bool = True


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "experiment",
        help="run one of the paper's experiments (paired Monte Carlo trials)",
        description=options.module_doc("gcs.experiments.runner"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", help="exposure | reward | coordination | scalability, or a TOML file")
    p.add_argument("--trials", type=options.positive_int, help="override the file's trial count")
    p.add_argument(
        "--workers", type=options.positive_int, default=1, help="parallel worker processes"
    )
    p.add_argument("--dask", metavar="ADDRESS", help="run trials on a Dask scheduler")
    options.add_out_folder(p, default="runs/experiment-NAME")
    p.add_argument("--fresh", action="store_true", help="ignore finished trials in --out")
    p.add_argument("--no-plots", action="store_true", help="do not draw the plots")
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> ExperimentCmdConfig:
    return ExperimentCmdConfig(
        name=a.name,
        trials=a.trials,
        workers=a.workers,
        dask=a.dask,
        out=a.out,
        fresh=a.fresh,
        plots=not a.no_plots,
    )


def _experiment_file(name: str) -> Path:
    if name.endswith(".toml") or os.sep in name:
        return Path(name)
    if name not in experiment_names():
        raise ValidationError(
            f"unknown experiment {name!r} (shipped: {', '.join(experiment_names())}; "
            "or give a .toml file)"
        )
    return experiment_path(name)


def run(config: ExperimentCmdConfig) -> int:
    from tqdm import tqdm

    from gcs.experiments.runner import run_experiment
    from gcs.experiments.spec import load_experiment

    spec = load_experiment(_experiment_file(config.name))
    if config.trials is not None:
        spec = replace(spec, trials=config.trials)
    out = config.out or Path("runs") / f"experiment-{spec.name}"
    if config.fresh and (out / "trials").exists():
        for f in (out / "trials").glob("*.json"):
            f.unlink()
    bar = tqdm(total=None, unit="trial", file=sys.stderr, dynamic_ncols=True, desc=f"{spec.name}")

    def progress(done: int, total: int) -> None:
        if bar.total != total:
            bar.reset(total=total)
        bar.n = done
        bar.refresh()

    wall = WallClock()
    result = run_experiment(
        spec,
        out,
        workers=config.workers,
        dask_address=config.dask,
        progress=progress,
        plots=config.plots,
    )
    bar.close()
    print((out / "table.md").read_text())
    print(
        f"{result.ran} trial runs done, {result.reused} reused from {out}/trials, "
        f"{wall.now():.0f} s; results: {out}/results.csv, {out}/table.md"
    )
    return 0
