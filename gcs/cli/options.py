"""The options the ``outrider`` subcommands share, each defined once: name, default, help text
and validation.

Values are checked by argparse ``type=`` functions, so a bad one stops the command before it
does anything, the way argparse reports its own errors (exit status 2)::

    outrider gcs: error: argument --speedup: must be > 0, got -1

Every subcommand module follows one pattern: ``add_parser(subparsers)`` adds its parser and
:func:`set_run` wires it to ``run(config_from_args(args))``, where ``config_from_args`` builds
the module's config dataclass and ``run(config) -> int`` is the exit status. This module stays
light: ``outrider --help`` builds every subcommand's parser.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from missions import mission_path
from planners.errors import ValidationError

__all__ = [
    "add_duration",
    "add_json",
    "add_max_time",
    "add_mission",
    "add_out_folder",
    "add_out_picture",
    "add_quiet",
    "add_rrd",
    "add_seed",
    "add_signing",
    "add_speedup",
    "add_view",
    "bbox",
    "checked",
    "default_mission",
    "existing_dir",
    "existing_file",
    "fraction",
    "module_doc",
    "non_negative_float",
    "non_negative_int",
    "port",
    "positive_float",
    "positive_int",
    "set_run",
    "sysid",
]

C = TypeVar("C")
T = TypeVar("T")

# -- value types (argparse ``type=``): an ArgumentTypeError's message follows "argument --X: "


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def positive_float(text: str) -> float:
    """A finite number > 0 (a speedup, a rate, a duration, a timeout)."""
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def non_negative_float(text: str) -> float:
    """A finite number >= 0 (a delay)."""
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def fraction(text: str) -> float:
    """A probability, 0..1."""
    value = _number(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in 0..1, got {text}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1 (a count)."""
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def non_negative_int(text: str) -> int:
    """An integer >= 0 (a count that may be zero)."""
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def port(text: str) -> int:
    """A TCP/UDP port, 0..65535 (0: an ephemeral port)."""
    value = _integer(text)
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port in 0..65535, got {text}")
    return value


def sysid(text: str) -> int:
    """A MAVLink system id, 1..255."""
    value = _integer(text)
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"must be a MAVLink system id in 1..255, got {text}")
    return value


def existing_file(text: str) -> Path:
    """The path of a file that exists."""
    path = Path(text)
    if not path.is_file():
        what = "is not a file" if path.exists() else "no such file"
        raise argparse.ArgumentTypeError(f"{what}: {text}")
    return path


def existing_dir(text: str) -> Path:
    """The path of a folder that exists."""
    path = Path(text)
    if not path.is_dir():
        what = "is not a folder" if path.exists() else "no such folder"
        raise argparse.ArgumentTypeError(f"{what}: {text}")
    return path


def checked(parse: Callable[[str], T]) -> Callable[[str], T]:
    """An argparse ``type=`` of a parser that raises :class:`ValidationError`: argparse shows
    its message (instead of ``invalid <name> value``)."""

    def wrapped(text: str) -> T:
        try:
            return parse(text)
        except ValidationError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    wrapped.__name__ = parse.__name__
    return wrapped


def bbox(text: str) -> tuple[float, float, float, float]:
    """``S,W,N,E`` in degrees (:func:`gcs.worlds.parse_bbox`), as an argparse ``type=``."""
    from gcs.worlds import parse_bbox  # heavy (the terrain loaders): only when a bbox is given

    return checked(parse_bbox)(text)


# -- the shared options


def add_mission(p: argparse.ArgumentParser, *, required: bool = False) -> None:
    """``--mission FILE`` (``args.mission``: a Path; None when optional and not given, see
    :func:`default_mission`)."""
    p.add_argument(
        "--mission",
        type=existing_file,
        required=required,
        default=None,
        metavar="FILE",
        help="mission file" if required else "mission file (default: the bundled default)",
    )


def default_mission(mission: Path | None) -> Path:
    """``--mission``, or the bundled ``missions/default.toml`` when it was not given."""
    return mission if mission is not None else mission_path("default")


def add_out_folder(p: argparse.ArgumentParser, *, default: str) -> None:
    """``--out DIR``, the folder a run writes into (``args.out``: None when not given; the
    command picks ``default``, which the help text names)."""
    p.add_argument(
        "--out", type=Path, default=None, metavar="DIR", help=f"output folder (default {default})"
    )


def add_out_picture(p: argparse.ArgumentParser, *, default: Path) -> None:
    """``--out FILE``, the picture a command draws."""
    p.add_argument(
        "--out",
        type=Path,
        default=default,
        metavar="FILE",
        help=f"picture to write (default {default})",
    )


def add_json(p: argparse.ArgumentParser) -> None:
    """``--json`` (``args.json``)."""
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")


def add_quiet(p: argparse.ArgumentParser) -> None:
    """``--quiet`` (``args.quiet``)."""
    p.add_argument("--quiet", action="store_true", help="no status lines")


def add_view(p: argparse.ArgumentParser) -> None:
    """``--view`` (``args.view``)."""
    p.add_argument("--view", action="store_true", help="spawn a Rerun viewer showing the mission")


def add_rrd(p: argparse.ArgumentParser) -> None:
    """``--rrd FILE`` (``args.rrd``: a Path or None)."""
    p.add_argument(
        "--rrd", type=Path, metavar="FILE", help="record the Rerun view to this .rrd file"
    )


def add_seed(p: argparse.ArgumentParser, *, default: int = 0) -> None:
    """``--seed N``, the procedural world's seed (``args.seed``)."""
    p.add_argument(
        "--seed", type=int, default=default, help=f"procedural world seed (default {default})"
    )


def add_speedup(
    p: argparse.ArgumentParser, *, default: float | None = None, note: str | None = None
) -> None:
    """``--speedup K`` (``args.speedup``), > 0. ``default`` None: the mission file's ``[sim]
    speedup`` (the command resolves it)."""
    where = (
        f"default {default:g}" if default is not None else "default: the mission's [sim] speedup"
    )
    p.add_argument(
        "--speedup",
        type=positive_float,
        default=default,
        metavar="K",
        help=f"simulated seconds per wall second ({f'{note}; ' if note else ''}{where})",
    )


def add_max_time(p: argparse.ArgumentParser) -> None:
    """``--max-time S`` (``args.max_time``: seconds > 0, or None)."""
    p.add_argument(
        "--max-time",
        type=positive_float,
        metavar="S",
        help="abort after this many mission seconds",
    )


def add_duration(
    p: argparse.ArgumentParser, *, default: float | None = None, note: str | None = None
) -> None:
    """``--duration S`` (``args.duration``: seconds > 0; None: no limit)."""
    p.add_argument(
        "--duration",
        type=positive_float,
        default=default,
        metavar="S",
        help="stop after this many simulated seconds"
        + (f" ({note})" if note else "")
        + (f" (default {default:g})" if default is not None else ""),
    )


def add_signing(p: argparse.ArgumentParser) -> None:
    """MAVLink 2 signing: ``--signing-key-file FILE`` or ``--signing-passphrase TEXT`` (one of
    them), and ``--signing-timestamp-file FILE``."""
    key = p.add_mutually_exclusive_group()
    key.add_argument(
        "--signing-key-file",
        type=existing_file,
        metavar="FILE",
        help="MAVLink 2 signing key (64 hex digits)",
    )
    key.add_argument("--signing-passphrase", help="MAVLink 2 signing key from a passphrase")
    p.add_argument(
        "--signing-timestamp-file",
        type=Path,
        metavar="FILE",
        help="last signing timestamp (default: <keyfile>.timestamp with a key file)",
    )


# -- wiring


def set_run(
    p: argparse.ArgumentParser,
    config_from_args: Callable[[argparse.Namespace], C],
    run: Callable[..., int],
) -> None:
    """The subcommand runs ``run(config_from_args(args))``: ``main`` calls ``args.func(args)``.
    Keyword arguments to ``args.func`` (collaborators a test injects) go on to ``run``."""

    def func(args: argparse.Namespace, **kwargs: Any) -> int:
        return run(config_from_args(args), **kwargs)

    p.set_defaults(func=func)


def module_doc(name: str) -> str:
    """The docstring of module ``name`` (a subcommand's description) read from its source,
    without importing it: its imports are heavy and ``outrider --help`` builds every parser."""
    spec = importlib.util.find_spec(name)
    if spec is not None and spec.origin is not None and spec.origin.endswith(".py"):
        tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
        doc = ast.get_docstring(tree, clean=False)
        if doc is not None:
            return doc
    return importlib.import_module(name).__doc__ or ""
