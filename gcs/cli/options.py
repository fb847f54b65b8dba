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
import ipaddress
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from missions import mission_path
from planners.errors import ValidationError

__all__ = [
    "add_duration",
    "add_foxglove",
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
    "foxglove_address",
    "fraction",
    "module_doc",
    "non_negative_float",
    "non_negative_int",
    "port",
    "positive_float",
    "positive_int",
    "set_run",
    "sysid",
    "view_web_address",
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


VIEW_WEB_HOST = "127.0.0.1"
VIEW_WEB_PORT = 9090  # Rerun's web viewer port; the gRPC server takes the next one


def _host_port(text: str, *, default_port: int, max_port: int, why: str = "") -> tuple[str, int]:
    """``[[HOST:]PORT]``: ``(host, port)``. HOST is an IP address (IPv6 in brackets, ``[::]``)
    or ``localhost``, default 127.0.0.1; PORT 0..``max_port`` (0: a free port)."""
    usage = f"expected [HOST:]PORT (e.g. {default_port} or 0.0.0.0:{default_port}), got {text!r}"
    t = text.strip()
    host_text, sep, port_text = t.rpartition(":")
    if not sep:
        host_text, port_text = VIEW_WEB_HOST, t
    elif host_text.startswith("[") and host_text.endswith("]"):
        host_text = host_text[1:-1]
    elif ":" in host_text:  # an IPv6 address without brackets: where does the port start?
        raise argparse.ArgumentTypeError(f"{usage} (write an IPv6 HOST in brackets: [::1]:PORT)")
    try:
        port_value = int(port_text)
    except ValueError:
        hint = ""
        if not sep:
            try:
                ipaddress.ip_address(t.strip("[]"))
                hint = f" (a HOST needs a PORT: {t}:{default_port})"
            except ValueError:
                pass
        raise argparse.ArgumentTypeError(usage + hint) from None
    if not 0 <= port_value <= max_port:
        raise argparse.ArgumentTypeError(f"PORT must be in 0..{max_port}{why}, got {port_text}")
    if host_text.lower() == "localhost":
        host_text = "127.0.0.1"
    try:
        host = str(ipaddress.ip_address(host_text))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"HOST must be an IP address to listen on (0.0.0.0: every interface; "
            f"127.0.0.1: this machine only) or localhost, got {host_text!r}"
        ) from None
    return host, port_value


def view_web_address(text: str) -> tuple[str, int]:
    """``[[HOST:]PORT]`` of ``--view-web``: ``(host, port)`` (:func:`_host_port`); PORT
    0..65534 (the gRPC server takes PORT+1; 0: free ports)."""
    return _host_port(
        text, default_port=VIEW_WEB_PORT, max_port=65534, why=" (the gRPC server takes PORT+1)"
    )


FOXGLOVE_PORT = 8765  # Foxglove's default WebSocket port


def foxglove_address(text: str) -> tuple[str, int]:
    """``[[HOST:]PORT]`` of ``--foxglove``: ``(host, port)`` (:func:`_host_port`)."""
    return _host_port(text, default_port=FOXGLOVE_PORT, max_port=65535)


def add_foxglove(p: argparse.ArgumentParser) -> None:
    """``--foxglove [[HOST:]PORT]`` (``args.foxglove``: ``(host, port)`` or None)."""
    p.add_argument(
        "--foxglove",
        type=foxglove_address,
        nargs="?",
        const=(VIEW_WEB_HOST, FOXGLOVE_PORT),
        default=None,
        metavar="[HOST:]PORT",
        help="serve the mission live to Foxglove (WebSocket, the log's topics; operator inputs "
        f"by service call or on /operator/input) on PORT (default {FOXGLOVE_PORT}) of HOST "
        f"(default {VIEW_WEB_HOST}: this machine only; 0.0.0.0 lets other machines in, "
        "unauthenticated: only on a network you trust)",
    )


def add_view(p: argparse.ArgumentParser, *, web_note: str | None = None) -> None:
    """``--view`` (``args.view``) and ``--view-web [[HOST:]PORT]`` (``args.view_web``: ``(host,
    port)`` or None; :func:`view_web_address`). ``web_note``: the command's own word on it."""
    p.add_argument(
        "--view", action="store_true", help="spawn a native Rerun viewer on this machine"
    )
    p.add_argument(
        "--view-web",
        type=view_web_address,
        nargs="?",
        const=(VIEW_WEB_HOST, VIEW_WEB_PORT),
        default=None,
        metavar="[HOST:]PORT",
        help="serve the Rerun view to a web browser: the web viewer on HTTP PORT (default "
        f"{VIEW_WEB_PORT}), the recording over gRPC on PORT+1, both on HOST (default "
        f"{VIEW_WEB_HOST}: this machine only; 0.0.0.0 lets other machines in); prints the URL "
        "to open; PORT 0: free ports" + (f"; {web_note}" if web_note else ""),
    )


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
