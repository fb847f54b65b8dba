"""``outrider experiment NAME``: run one of the paper's experiments (gcs/experiments), or its
world's headroom check.

``--world FILE_OR_WINDOW`` (and ``--bbox S,W,N,E``) replace the experiment file's
``[experiment.world]``: an OSM extract, or one of the named windows of :data:`OSM_WINDOWS` (the
best 5 x 5 km windows of the team's extracts, found in ``$OUTRIDER_OSM_DIR``, by default
``../shared/osm`` beside the checkout). ``--headroom`` (or ``outrider experiment headroom
[NAME]``) runs the world's headroom check (:mod:`gcs.experiments.headroom`) over the
experiment's trial draws instead of the experiment.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs.cli import options
from gcs.clock import WallClock
from missions import experiment_names, experiment_path
from planners.errors import ValidationError

if TYPE_CHECKING:
    from gcs.experiments.spec import ExperimentSpec


#: Named OSM windows for ``--world``: (file in the OSM folder, (south, west, north, east)), the
#: best 5 x 5 km windows of ``shared/osm/SOURCES.md``.
OSM_WINDOWS: dict[str, tuple[str, tuple[float, float, float, float]]] = {
    "bayreuth": ("north-bayreuth-2014.osm.gz", (49.9721, 11.5296, 50.0173, 11.5995)),
    "liechtenstein": ("liechtenstein-2021-10-28.osm.pbf", (47.1834, 9.5041, 47.2286, 9.5702)),
}


def osm_dir() -> Path:
    """Where the named windows' extracts are: ``$OUTRIDER_OSM_DIR``, else ``../shared/osm``
    beside the checkout."""
    env = os.environ.get("OUTRIDER_OSM_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "osm"


@dataclass(frozen=True)
class ExperimentCmdConfig:
    name: str  # a shipped experiment's name or a TOML file
    trials: int | None = None  # None: the file's
    workers: int = 1
    dask: str | None = None
    out: Path | None = None  # None: runs/experiment-<the experiment's name>[-<world>]
    fresh: bool = False
    plots: bool = True
    world: str | None = None  # an OSM file or a name of OSM_WINDOWS; None: the file's
    bbox: tuple[float, float, float, float] | None = None  # None: the window's or the file's
    headroom: bool = False  # run the headroom check instead of the experiment
    json: bool = False  # (headroom) print the result as JSON
    settings: tuple[str, ...] = ()  # KEY=VALUE overrides of the experiment file


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "experiment",
        help="run one of the paper's experiments (paired Monte Carlo trials)",
        description=options.module_doc("gcs.experiments.runner"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "name",
        help="exposure | reward | coordination | scalability, or a TOML file; "
        "'headroom [NAME]' runs NAME's headroom check (as --headroom)",
    )
    p.add_argument(
        "experiment", nargs="?", help=argparse.SUPPRESS
    )  # the NAME of 'experiment headroom NAME'
    p.add_argument("--trials", type=options.positive_int, help="override the file's trial count")
    p.add_argument(
        "--workers", type=options.positive_int, default=1, help="parallel worker processes"
    )
    p.add_argument("--dask", metavar="ADDRESS", help="run trials on a Dask scheduler")
    options.add_out_folder(p, default="runs/experiment-NAME[-WORLD]")
    p.add_argument("--fresh", action="store_true", help="ignore finished trials in --out")
    p.add_argument("--no-plots", action="store_true", help="do not draw the plots")
    p.add_argument(
        "--world",
        metavar="FILE_OR_WINDOW",
        help="run on this OSM extract, or on a named window ("
        + ", ".join(OSM_WINDOWS)
        + " in $OUTRIDER_OSM_DIR, default ../shared/osm), instead of the file's world",
    )
    p.add_argument(
        "--bbox",
        type=options.bbox,
        metavar="S,W,N,E",
        help="crop the OSM world to this window [deg] (default: the named window's, or the "
        "experiment file's)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="settings",
        help="override a value of the experiment file (repeatable): KEY a dotted path such as "
        "experiment.setup.threat_radius_m or condition.uavs (every condition), VALUE in TOML "
        "(--set 'experiment.setup.threat_radius_m=[100, 250]')",
    )
    p.add_argument(
        "--headroom",
        action="store_true",
        help="run the world's headroom check (E_base of the time-optimal vs the base-optimal "
        "route over the trial draws) instead of the experiment",
    )
    p.add_argument(
        "--json", action="store_true", help="with --headroom: print the result as one JSON object"
    )
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> ExperimentCmdConfig:
    name, headroom = a.name, a.headroom
    if name == "headroom":
        name, headroom = a.experiment or "exposure", True
    elif a.experiment is not None:
        raise ValidationError(
            f"unexpected argument {a.experiment!r} (only 'experiment headroom NAME' takes two)"
        )
    if a.json and not headroom:
        raise ValidationError("--json goes with --headroom")
    return ExperimentCmdConfig(
        name=name,
        trials=a.trials,
        workers=a.workers,
        dask=a.dask,
        out=a.out,
        fresh=a.fresh,
        plots=not a.no_plots,
        world=a.world,
        bbox=a.bbox,
        headroom=headroom,
        json=a.json,
        settings=tuple(a.settings),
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


def _world(spec: ExperimentSpec, config: ExperimentCmdConfig) -> tuple[ExperimentSpec, str]:
    """``spec`` with ``--world``/``--bbox`` applied, and the world's label for folder names."""
    if config.world is None:
        if config.bbox is None:
            return spec, ""
        if spec.osm is None:
            raise ValidationError(
                f"--bbox needs an OSM world: {spec.name} runs on the procedural world; "
                "give --world FILE_OR_WINDOW too"
            )
        return replace(spec, bbox=config.bbox), ""
    path = Path(config.world).expanduser()
    if config.world in OSM_WINDOWS and not path.exists():
        file, window = OSM_WINDOWS[config.world]
        path, label = osm_dir() / file, config.world
        if not path.is_file():
            raise ValidationError(
                f"--world {config.world}: its extract {path} is not there (set OUTRIDER_OSM_DIR "
                "to the folder holding it, or give the file)"
            )
        bbox: tuple[float, float, float, float] | None = config.bbox or window
    elif path.is_file():
        label, bbox = path.name.split(".")[0], config.bbox
    else:
        raise ValidationError(
            f"--world {config.world}: no such OSM file, nor a named window "
            f"({', '.join(OSM_WINDOWS)})"
        )
    return replace(spec, osm=str(path), bbox=bbox), label


def run(config: ExperimentCmdConfig) -> int:
    from gcs.experiments.spec import load_experiment

    spec, label = _world(load_experiment(_experiment_file(config.name), config.settings), config)
    if config.trials is not None:
        spec = replace(spec, trials=config.trials)
    out = config.out or Path("runs") / f"experiment-{spec.name}{'-' + label if label else ''}"
    if config.headroom:
        return _run_headroom(spec, out, config)
    return _run_experiment(spec, out, config)


def _bar(desc: str) -> tuple[Any, Any]:
    from tqdm import tqdm

    bar = tqdm(total=None, unit="trial", file=sys.stderr, dynamic_ncols=True, desc=desc)

    def progress(done: int, total: int) -> None:
        if bar.total != total:
            bar.reset(total=total)
        bar.n = done
        bar.refresh()

    return bar, progress


def _run_headroom(spec: ExperimentSpec, out: Path, config: ExperimentCmdConfig) -> int:
    import json

    from gcs.experiments.headroom import headroom_markdown, measure_headroom, write_headroom

    bar, progress = _bar(f"{spec.name} headroom")
    result = measure_headroom(spec, progress=progress)
    bar.close()
    paths = write_headroom(result, out, plots=config.plots)
    if config.json:
        print(json.dumps(result.as_dict(), indent=2))
    else:
        print(headroom_markdown(result))
        print(f"{result.verdict}; written: {', '.join(map(str, paths))}")
    return 0


def _run_experiment(spec: ExperimentSpec, out: Path, config: ExperimentCmdConfig) -> int:
    from gcs.experiments.runner import run_experiment

    if config.fresh and (out / "trials").exists():
        for f in (out / "trials").glob("*.json"):
            f.unlink()
    bar, progress = _bar(spec.name)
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
