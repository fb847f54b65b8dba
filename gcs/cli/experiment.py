"""``outrider experiment NAME``: run one of the paper's experiments (gcs/experiments)."""

from __future__ import annotations

import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from gcs.clock import WallClock
from gcs.experiments.runner import __doc__ as DESCRIPTION
from gcs.experiments.runner import run_experiment
from gcs.experiments.spec import load_experiment
from planners.errors import ValidationError


def add_parser(sub: Any) -> None:
    import argparse

    p = sub.add_parser(
        "experiment",
        help="run one of the paper's experiments (paired Monte Carlo trials)",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", help="exposure | reward | coordination | scalability, or a TOML file")
    p.add_argument("--trials", type=int, help="override the file's trial count")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    p.add_argument("--dask", metavar="ADDRESS", help="run trials on a Dask scheduler")
    p.add_argument("--out", type=Path, help="output folder (default runs/experiment-NAME)")
    p.add_argument("--fresh", action="store_true", help="ignore finished trials in --out")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=_main)


def _main(a: Any) -> int:
    from missions import experiment_names, experiment_path

    if a.name.endswith(".toml") or os.sep in a.name:
        path = Path(a.name)
    else:
        if a.name not in experiment_names():
            raise ValidationError(
                f"unknown experiment {a.name!r} (shipped: {', '.join(experiment_names())}; "
                "or give a .toml file)"
            )
        path = experiment_path(a.name)
    spec = load_experiment(path)
    if a.trials is not None:
        if a.trials < 1:
            raise ValidationError("--trials must be >= 1")
        spec = replace(spec, trials=a.trials)
    if a.workers < 1:
        raise ValidationError("--workers must be >= 1")
    out = a.out or Path("runs") / f"experiment-{spec.name}"
    if a.fresh and (out / "trials").exists():
        for f in (out / "trials").glob("*.json"):
            f.unlink()
    from tqdm import tqdm

    bar = tqdm(total=None, unit="trial", file=sys.stderr, dynamic_ncols=True, desc=f"{spec.name}")

    def progress(done: int, total: int) -> None:
        if bar.total != total:
            bar.reset(total=total)
        bar.n = done
        bar.refresh()

    wall = WallClock()
    result = run_experiment(
        spec, out, workers=a.workers, dask_address=a.dask, progress=progress, plots=not a.no_plots
    )
    bar.close()
    print((out / "table.md").read_text())
    print(
        f"{result.ran} trial runs done, {result.reused} reused from {out}/trials, "
        f"{wall.now():.0f} s; results: {out}/results.csv, {out}/table.md"
    )
    return 0
