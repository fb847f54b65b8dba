"""The Rerun view of a mission: live in a spawned native viewer (``--view``), live in a web
browser on any machine (``--view-web [[HOST:]PORT]``), and/or an ``.rrd`` file (``--rrd FILE``);
any of them together.

:class:`MissionView` is fed what the live GCS and ``outrider replay`` have anyway: the JSON
records of each controller step (:mod:`gcs.records`), the belief layers every few seconds of
mission time, and a few scalar metrics. It logs to its own :class:`rerun.RecordingStream` (never
the global one), so several views (and tests) never mix.

Time: one timeline, ``mission``, a duration in seconds of mission time (``now_s``).

Coordinates (the ``world`` 2D space). Rerun's 2D views have x right and y *down*, like image
pixels. The world frame is UTM metres (x east, y north) with very large values that float32
(Rerun's positions) cannot hold to the metre, so the view uses metres from the grid's
north-west corner::

    u = x - grid.origin_x_m      # metres east of the western edge   (screen right)
    v = grid.origin_y_m - y      # metres south of the northern edge (screen down)

North is up on screen, east to the right. Cell ``[r, c]`` covers ``u in [c, c+1) * d`` and
``v in [r, r+1) * d`` (``d`` the cell size), exactly image pixel ``(x=c, y=r)`` scaled by ``d``:
every raster (terrain, layers) is logged as an image whose pixel ``[row, col]`` is the cell
``[row, col]`` (or a block of ``f x f`` cells for big grids), with a static
``Transform3D(scale=d * f)`` on its entity. :func:`world_to_view` / :func:`view_to_world` are the
mapping.

Entity layout::

    world/terrain                  terrain classes, palette PNG (static)
    world/layers/<layer>           exposure | entropy | reward | ownership, palette PNG
                                   (+ AnyValues value_min / value_max / scale of its colours)
    world/start_goal               start and goal markers (static)
    world/vehicles                 all vehicles, one point each, coloured and labelled
    world/trails/<name>/<k>        flown trail, k-th segment (segments of TRAIL_SEGMENT_POINTS)
    world/footprints               the last sensor footprints (discs)
    world/threats                  detected threat zones (circles), "T<id> x<multiplier>";
                                   the operator's reports too (ids -1, -2, ...)
    world/no_go                    the operator's no-go areas for the UGV, labelled by name
    world/ugv_route                commanded UGV route; world/ugv_route/waypoints its waypoints
    world/plans/<name>             each UAV's planned path
    map/area, map/start_goal       grid outline, start/goal (static, lat/lon)
    map/vehicles                   vehicles (GeoPoints, every GEO_PERIOD_S of mission time)
    map/ugv_route, map/plans/<name>, map/threats, map/no_go   (GeoLineStrings)
    metrics/<name>                 time series (Scalars)
    legend                         colours of vehicles, terrain and layers (static text)

The default blueprint shows one 2D map per layer (tabs; vehicles, trails, route, plans and
threats drawn over each), the map view and the time series. :func:`blueprint_entity_paths`
lists the entity paths it names and :func:`missing_entity_paths` those that match nothing in a
recording (the tests check the blueprint against a recorded mission with them).

Web viewer (``--view-web``, for a headless GCS). The GCS process serves the recording over gRPC
itself (rerun's relay server sink on ``HOST:PORT+1``); a child ``rerun`` process (the
binary of rerun-sdk) serves the Rerun web viewer -- HTML and Wasm only -- over HTTP on
``HOST:PORT``; the browser loads the page from there and reads the data from the gRPC port, so
both must be reachable from it. :class:`MissionView` says where to point the browser in
``web_url`` (the command line prints it: one line, on the status stream). Defaults: HOST
``127.0.0.1`` (this machine only; give ``0.0.0.0`` -- or ``[::]`` -- to let other machines in,
the URL then names this machine by its host name), PORT 9090 (Rerun's web viewer port) and
the gRPC server on PORT+1 (9091: off 9876, the port of the native viewer that ``--view``
spawns, so both work together); PORT 0 takes two free ports. A port already in use is a
:class:`ValidationError` naming it. The gRPC server keeps what was logged for viewers that
connect late, at most WEB_MEMORY_LIMIT (512 MiB: hours of a mission; beyond it the oldest
messages are dropped, static data never); it accepts browser requests from pages served on
PORT of any host (CORS). The server stops when the view is closed (the end of the mission);
a browser keeps what it received. ``outrider replay --view-web`` serves the finished re-drawn
recording instead (:func:`serve_recording`: the child ``rerun`` serves the file over gRPC as
well) until Ctrl-C.

Cost: a step logs the vehicles' positions (one call) and, only when something changed, a
trail segment, footprints, threats, route or plans; lat/lon points once a second of mission
time. Layers are colour-mapped here (matplotlib colormaps, the colours of :mod:`gcs.observe.plots`)
into 8-bit palette PNGs (small, lossless, -1/NaN transparent), downsampled to at most
MAX_LAYER_PX pixels a side, and a layer that did not change since the last call is not sent
again. A view's steps are logged from one thread; its layers and scalars may come from one
other thread at a time (the live GCS draws them on its layers thread): rerun's time is set per
thread, and the layers touch only their own state.
"""

from __future__ import annotations

import http.client
import importlib.util
import io
import logging
import math
import re
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any
from urllib.parse import quote

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike, NDArray

from gcs.clock import WallClock
from gcs.net.ports import check_port_free, free_ports
from gcs.observe.raster import block_means
from planners.errors import ValidationError
from planners.grid import Grid
from planners.terrain import TerrainClass, TerrainMap

__all__ = [
    "LAYER_NAMES",
    "TIMELINE",
    "WEB_MEMORY_LIMIT",
    "MissionView",
    "WebViewer",
    "blueprint_entity_paths",
    "missing_entity_paths",
    "serve_recording",
    "view_entity_paths",
    "view_to_world",
    "web_ports",
    "world_to_view",
]

TIMELINE = "mission"
LAYER_NAMES = ("exposure", "entropy", "reward", "ownership")

# vehicle colours: index 0 the UGV, then the UAVs (cycled); ownership uses the UAV colours
UGV_COLOR = "#00e5ff"
UAV_COLORS = (
    "#ff7f0e",
    "#1f77b4",
    "#e377c2",
    "#bcbd22",
    "#9467bd",
    "#8c564b",
    "#17becf",
    "#f0e442",
)
LOST_COLOR = "#808080"
THREAT_COLOR = "#ff2020"
NO_GO_COLOR = "#ff9900"
START_COLOR = "#ffffff"
GOAL_COLOR = "#ffd700"
LAYER_CMAPS = {"exposure": "magma", "entropy": "viridis", "reward": "cividis"}
LAYER_OPACITY = {"exposure": 1.0, "entropy": 1.0, "reward": 1.0, "ownership": 0.6}

# draw order (higher on top)
_Z = {
    "terrain": -20.0,
    "layers": -10.0,
    "ownership": -9.0,
    "footprints": 5.0,
    "trails": 10.0,
    "route": 15.0,
    "plans": 16.0,
    "threats": 20.0,
    "no_go": 21.0,
    "start_goal": 25.0,
    "vehicles": 30.0,
}

_TRANSPARENT = 255  # palette index of "no value"
_log = logging.getLogger(__name__)


def _relay_sink() -> Any:
    """rerun's gRPC server sink: ``RelayServerSink`` (0.47 renamed it), ``GrpcServerSink``
    before."""
    return getattr(rr, "RelayServerSink", None) or rr.GrpcServerSink


def world_to_view(grid: Grid, x: ArrayLike, y: ArrayLike) -> tuple[NDArray[Any], NDArray[Any]]:
    """World UTM ``(x, y)`` [m] -> the view's 2D space ``(u, v)``: metres east of the grid's
    western edge and metres south of its northern edge (Rerun 2D: y down, so north is up)."""
    return (
        np.asarray(x, dtype=np.float64) - grid.origin_x_m,
        grid.origin_y_m - np.asarray(y, dtype=np.float64),
    )


def view_to_world(grid: Grid, u: ArrayLike, v: ArrayLike) -> tuple[NDArray[Any], NDArray[Any]]:
    """Inverse of :func:`world_to_view`."""
    return (
        np.asarray(u, dtype=np.float64) + grid.origin_x_m,
        grid.origin_y_m - np.asarray(v, dtype=np.float64),
    )


def _rgb(hex_colour: str) -> tuple[int, int, int]:
    h = hex_colour.lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)


def _packed(hex_colour: str, alpha: int = 255) -> int:
    """0xRRGGBBAA, the cheapest colour form for Rerun."""
    r, g, b = _rgb(hex_colour)
    return (r << 24) | (g << 16) | (b << 8) | (alpha & 0xFF)


def _entity_part(name: str) -> str:
    return str(rr.escape_entity_path_part(str(name)))


def downsample_factor(shape: tuple[int, int], max_px: int) -> int:
    """Block size ``f`` so that a ``shape`` raster becomes at most ``max_px`` pixels a side."""
    return max(1, math.ceil(max(shape) / max(1, int(max_px))))


def _block_sample(a: NDArray[Any], f: int) -> NDArray[Any]:
    """The centre cell of each ``f x f`` block (for categorical rasters)."""
    if f == 1:
        return a
    rows, cols = a.shape
    ri = np.minimum(np.arange(math.ceil(rows / f)) * f + f // 2, rows - 1)
    ci = np.minimum(np.arange(math.ceil(cols / f)) * f + f // 2, cols - 1)
    sampled: NDArray[Any] = a[np.ix_(ri, ci)]
    return sampled


def _cmap_palette(name: str) -> NDArray[np.uint8]:
    """256 RGB entries: 255 colours of a matplotlib colormap, then the transparent index."""
    from matplotlib import colormaps

    rgb = colormaps[name](np.linspace(0.0, 1.0, 255))[:, :3]
    pal = np.zeros((256, 3), dtype=np.uint8)
    pal[:255] = np.round(rgb * 255.0).astype(np.uint8)
    return pal


def _palette(colours: Sequence[str]) -> NDArray[np.uint8]:
    pal = np.zeros((256, 3), dtype=np.uint8)
    for i, c in enumerate(colours[:255]):
        pal[i] = _rgb(c)
    return pal


def _png(index: NDArray[np.uint8], palette: NDArray[np.uint8], transparent: bool) -> bytes:
    """An 8-bit palette PNG (palette index 255 transparent when ``transparent``)."""
    from PIL import Image

    idx = np.ascontiguousarray(index, dtype=np.uint8)
    im = Image.frombytes("P", (idx.shape[1], idx.shape[0]), idx.tobytes())
    im.putpalette(palette.astype(np.uint8).ravel().tolist())
    buf = io.BytesIO()
    if transparent:
        im.save(buf, format="PNG", transparency=_TRANSPARENT)
    else:
        im.save(buf, format="PNG")
    return buf.getvalue()


def colour_index(
    name: str, values: NDArray[Any], factor: int = 1
) -> tuple[NDArray[np.uint8], float, float]:
    """Palette indices of a layer (downsampled by ``factor``), and the value range they span.

    ``exposure``: log scale between the smallest positive and the largest value; ``entropy``
    and ``reward``: linear from min(0, smallest) to the largest; non-finite (and, for the log
    scale, non-positive) values are transparent. ``ownership``: the owner index itself (-1 or
    any negative: transparent).
    """
    if name == "ownership":
        own = _block_sample(np.asarray(values), factor)
        own = np.where(np.isfinite(own), own, -1).astype(np.int64)
        idx = np.where(own < 0, _TRANSPARENT, np.minimum(own, 254)).astype(np.uint8)
        return idx, -1.0, float(own.max(initial=-1))
    a = (
        np.asarray(values, dtype=np.float64)
        if factor == 1
        else block_means(values, factor, finite_only=True)
    )
    if name == "exposure":
        ok = np.isfinite(a) & (a > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(ok, np.log(np.where(ok, a, 1.0)), np.nan)
    else:
        ok = np.isfinite(a)
        t = np.where(ok, a, np.nan)
    if not ok.any():
        return np.full(a.shape, _TRANSPARENT, dtype=np.uint8), math.nan, math.nan
    lo, hi = float(np.min(t[ok])), float(np.max(t[ok]))
    if name != "exposure":
        lo = min(lo, 0.0)
        if name == "entropy":
            hi = max(hi, 1.0)  # Bernoulli entropy in bits: a fixed 0..1 scale unless larger
    span = hi - lo
    scaled = (t - lo) / span if span > 0 else np.zeros_like(t)
    idx = np.where(ok, np.clip(np.floor(np.nan_to_num(scaled) * 255.0), 0, 254), _TRANSPARENT)
    if name == "exposure":
        return idx.astype(np.uint8), math.exp(lo), math.exp(hi)
    return idx.astype(np.uint8), lo, hi


# ---- what a blueprint names -------------------------------------------------------------------
def view_entity_paths(origin: str, contents: str | Iterable[str] | None = None) -> set[str]:
    """The entity paths one view names: its ``origin`` (as ``origin/**``: the view needs
    something at or under it) and each ``+`` rule of its ``contents`` query (``$origin``
    substituted; a rule without a sign is a ``+`` rule; ``/**`` kept: something at or under
    that path). ``-`` rules only take entities out and name nothing that must exist. ``contents``
    None: Rerun's default, ``$origin/**``."""
    root = "/" + str(origin).strip().strip("/")
    rules: list[str] = []
    for expr in [contents] if contents is None or isinstance(contents, str) else contents:
        rules += str("$origin/**" if expr is None else expr).splitlines()
    out = {root.rstrip("/") + "/**"}
    for rule in rules:
        rule = rule.strip()
        if not rule or rule.startswith("-"):
            continue
        path = rule.removeprefix("+").strip().replace("$origin", root.rstrip("/"))
        out.add("/" + path.lstrip("/"))
    return out


def blueprint_entity_paths(blueprint: Any) -> set[str]:
    """Every entity path a Rerun blueprint (``rerun.blueprint.Blueprint``, a container or a
    view) names, over all its views (:func:`view_entity_paths`)."""
    import rerun.blueprint as rrb

    out: set[str] = set()
    stack: list[Any]
    if isinstance(blueprint, rrb.Blueprint):  # no root container: automatic views, no names
        stack = [blueprint.root_container] if hasattr(blueprint, "root_container") else []
    else:
        stack = [blueprint]
    while stack:
        part = stack.pop()
        if isinstance(part, rrb.Container):
            stack.extend(part.contents)
        elif isinstance(part, rrb.View):
            contents = part.contents
            if not (contents is None or isinstance(contents, str | list | tuple)):
                raise ValidationError(f"cannot read the contents of view {part.name!r}")
            out |= view_entity_paths(str(part.origin), contents)
        else:
            raise ValidationError(f"not a blueprint part: {type(part).__name__}")
    return out


def missing_entity_paths(named: Iterable[str], recorded: Iterable[str]) -> list[str]:
    """The names of :func:`blueprint_entity_paths` that match no entity of ``recorded`` (the
    entity paths of a recording), sorted: an exact path must be recorded; ``P/**`` needs an
    entity ``P`` or one under it."""
    paths = {"/" + str(p).strip("/") for p in recorded}
    missing = []
    for name in named:
        if name.endswith("/**"):
            prefix = "/" + name[:-3].strip("/")
            under = "/" if prefix == "/" else prefix + "/"
            if not any(p == prefix or p.startswith(under) for p in paths):
                missing.append(name)
        elif "/" + name.strip("/") not in paths:
            missing.append(name)
    return sorted(missing)


# ---- the web viewer ---------------------------------------------------------------------------
WEB_MEMORY_LIMIT = "512MiB"  # what the gRPC server keeps for late viewers (oldest dropped first)
_WILDCARDS = ("0.0.0.0", "::")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _url_host(host: str) -> str:
    """The host a browser reaches: this machine's name for a wildcard bind, IPv6 bracketed."""
    name = socket.gethostname() if host in _WILDCARDS else host
    return f"[{name}]" if ":" in name else name


def _local_host(host: str) -> str:
    """Where this process reaches a server bound to ``host``."""
    return {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)


def web_ports(host: str, port: int) -> tuple[int, int]:
    """``(web viewer HTTP port, gRPC port)`` for ``--view-web HOST:PORT``: ``PORT`` and
    ``PORT + 1`` (PORT 0: two free ports), both checked free (:class:`ValidationError` naming
    a port in use)."""
    port = int(port)
    if not 0 <= port <= 65534:
        raise ValidationError(f"web viewer port must be in 0..65534, got {port}")
    if port == 0:
        web, grpc = free_ports(host, 2)
    else:
        web, grpc = port, port + 1
    check_port_free(host, web, "the Rerun web view's viewer (HTTP)")
    check_port_free(host, grpc, "the Rerun web view's recording (gRPC)")
    return web, grpc


def _serves_http(host: str, port: int) -> bool:
    """``GET /`` on ``host:port`` answers 200 (no proxy in between)."""
    conn = http.client.HTTPConnection(host, port, timeout=2.0)
    try:
        conn.request("GET", "/")
        response = conn.getresponse()
        response.read()
        return response.status == 200
    except (OSError, http.client.HTTPException):
        return False
    finally:
        conn.close()


def _accepts(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=2.0):
            return True
    except OSError:
        return False


def _rerun_executable() -> str:
    """The ``rerun`` binary that rerun-sdk ships (not the Python wrapper on PATH: stopping the
    wrapper would leave the binary running)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        exe = Path(spec.origin).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if exe.is_file():
            return str(exe)
    raise ValidationError("the Rerun web viewer needs the rerun binary of rerun-sdk (rerun_cli)")


def _die_with_parent() -> Callable[[], None] | None:
    """Linux: a function for ``preexec_fn`` that makes the child get SIGTERM when the thread
    that started it ends (the process killed, even by SIGKILL): no web server left behind."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, before the fork
    pr_set_pdeathsig = 1

    def preexec() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGTERM))

    return preexec


class WebViewer:
    """The Rerun web viewer served over HTTP on ``host:web_port`` by a child ``rerun`` process,
    pointed at the gRPC server on ``host:grpc_port``: this process's (``recording`` None; see
    :class:`MissionView`) or, with ``recording`` (an .rrd), the child's own, serving that file
    (at most ``memory_limit`` of it kept). Ready when constructed (:class:`ValidationError` when
    it did not come up, naming a port in use); ``url`` is the page to open; :meth:`close` stops
    it. The ports are taken as given (see :func:`web_ports`)."""

    START_TIMEOUT_S = 60.0  # the first start of the ~300 MB binary can be slow on a cold disk
    STOP_TIMEOUT_S = 10.0

    def __init__(
        self,
        host: str,
        web_port: int,
        grpc_port: int,
        *,
        recording: Path | None = None,
        memory_limit: str = WEB_MEMORY_LIMIT,
    ) -> None:
        self.host = host
        self.web_port = int(web_port)
        self.grpc_port = int(grpc_port)
        self.grpc_url = f"rerun+http://{_url_host(host)}:{self.grpc_port}/proxy"
        self.url = f"http://{_url_host(host)}:{self.web_port}/?url={quote(self.grpc_url, safe='')}"
        args = [_rerun_executable(), "--serve-web", "--bind", host]
        args += ["--web-viewer-port", str(self.web_port)]
        if recording is None:  # only the page: its data comes from the gRPC server named
            args.append(self.grpc_url)
        else:
            if not Path(recording).is_file():
                raise ValidationError(f"no such Rerun recording: {recording}")
            args += ["--port", str(self.grpc_port), "--server-memory-limit", memory_limit]
            args += ["--cors-allow-origin", f"http://*:{self.web_port}", str(recording)]
        self._log = tempfile.TemporaryFile()  # the child's output, for the error of a failed start
        self._closed = False
        self._proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # a Ctrl-C at the terminal is for the GCS, which stops this
            preexec_fn=_die_with_parent(),
        )
        try:
            self._wait_ready(grpc=recording is not None)
        except BaseException:
            self.close()
            raise

    def _wait_ready(self, grpc: bool) -> None:
        """Until the page is served by the child (an HTTP 200 from its port while it runs: a
        foreign program on the port does not count) and, with ``grpc``, its gRPC port accepts;
        a :class:`ValidationError` when the child ended or START_TIMEOUT_S passed."""
        clock = WallClock()
        here = _local_host(self.host)
        while True:
            up = _serves_http(here, self.web_port) and (not grpc or _accepts(here, self.grpc_port))
            rc = self._proc.poll()
            if up and rc is None:
                return
            if rc is not None or clock.now() > self.START_TIMEOUT_S:
                raise ValidationError(self._start_error(rc))
            clock.sleep(0.05)

    def _start_error(self, rc: int | None) -> str:
        self._log.seek(0)
        text = _ANSI.sub("", self._log.read().decode("utf-8", "replace"))
        where = f"{self.host}:{self.web_port}"
        if "address already in use" in text.lower():
            taken = self.grpc_port if re.search(rf":{self.grpc_port}\b", text) else self.web_port
            return (
                f"port {taken} on {self.host} is already in use: the Rerun web viewer cannot "
                "serve there (choose another port)"
            )
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        errors = [ln for ln in lines if "ERROR" in ln or "error:" in ln.lower()] or lines[-1:]
        why = f" (exit status {rc})" if rc is not None else f" within {self.START_TIMEOUT_S:g} s"
        return f"the Rerun web viewer did not start on {where}{why}" + (
            f": {errors[-1]}" if errors else ""
        )

    def close(self) -> None:
        """Stop the child (its ports are free afterwards); idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=self.STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._log.close()

    def __enter__(self) -> WebViewer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def serve_recording(
    rrd: Path, web: tuple[str, int], *, memory_limit: str = WEB_MEMORY_LIMIT
) -> WebViewer:
    """Serve a finished recording (an .rrd, its blueprint with it) to the web viewer at
    ``web = (host, port)`` (:func:`web_ports`) until the returned viewer is closed."""
    host, port = web
    web_port, grpc_port = web_ports(host, port)
    return WebViewer(host, web_port, grpc_port, recording=Path(rrd), memory_limit=memory_limit)


class MissionView:
    """A Rerun recording of one mission (see the module docstring for what goes where).

    ``names``: the vehicles in controller order (index 0 the UGV, 1..N the UAVs). ``spawn``
    starts (or reuses) a local Rerun viewer and streams to it; ``rrd`` writes that file;
    ``web = (host, port)`` serves the recording over gRPC from this process (on ``port + 1``,
    at most WEB_MEMORY_LIMIT kept for late viewers) and the Rerun web viewer over HTTP (on
    ``port``; 0: free ports), the page to open in ``web_url`` (see the module docstring). Any
    of them may be given together. With none the view is disabled and every call is a cheap
    no-op.
    """

    TRAIL_STEP_M = 20.0  # a flown trail gains a point when the vehicle moved this far
    TRAIL_SEGMENT_POINTS = 32  # points per trail segment entity (older ones are never re-sent)
    GEO_PERIOD_S = 1.0  # lat/lon vehicle points at most this often (mission time)
    MAX_LAYER_PX = 1024  # rasters bigger than this a side are block-averaged
    VIEWER_PORT = 9876  # the native viewer that ``spawn`` starts
    FLUSH_TIMEOUT_S = 5.0
    WEB_MEMORY_LIMIT = WEB_MEMORY_LIMIT

    def __init__(
        self,
        grid: Grid,
        terrain: TerrainMap,
        names: Sequence[str],
        *,
        spawn: bool = False,
        rrd: Path | None = None,
        web: tuple[str, int] | None = None,
        start_xy: tuple[float, float] | None = None,
        goal_xy: tuple[float, float] | None = None,
        application_id: str = "outrider",
    ) -> None:
        if terrain.classes.shape != grid.shape:
            raise ValidationError(
                f"terrain raster shape {terrain.classes.shape} != view grid shape {grid.shape}"
            )
        if not names:
            raise ValidationError("MissionView needs the vehicle names (index 0 the UGV)")
        self.grid = grid
        self.names = [str(n) for n in names]
        self._paths = [_entity_part(n) for n in self.names]
        self.enabled = bool(spawn) or rrd is not None or web is not None
        self.rrd = None if rrd is None else Path(rrd)
        self.web_url: str | None = None  # the page to open with ``web``
        self.web_viewer: WebViewer | None = None  # serving ``web``
        self._closed = False
        self.factor = downsample_factor(grid.shape, self.MAX_LAYER_PX)
        self.scale_m = grid.cell_size_m * self.factor  # metres per raster pixel
        n = len(self.names)
        self._xy = np.zeros((n, 2))  # last view position (u, v) of each vehicle
        self._seen = np.zeros(n, dtype=bool)
        self._active = np.ones(n, dtype=bool)
        self._style_key: tuple[bytes, bytes] | None = None
        self._colours = np.array([self._vehicle_colour(i) for i in range(n)], dtype=np.uint32)
        self._trail: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self._trail_seg = [0] * n
        self._trail_styled = [False] * n
        self._threats: dict[int, tuple[float, float, float, float]] = {}
        self._reported = 0  # operator-reported threats so far (the controller's ids -1, -2, ..)
        self._no_go: dict[str, NDArray[np.float64]] = {}  # name -> closed ring (world metres)
        self._last_geo_s = -math.inf
        self._plans_styled: set[int] = set()
        self._last_layer: dict[str, tuple[bytes, float, float]] = {}
        self._palettes: dict[str, NDArray[np.uint8]] = {}
        self.steps = 0
        if not self.enabled:
            self._rec: rr.RecordingStream | None = None
            return
        if self.rrd is not None and self.rrd.is_dir():
            raise ValidationError(f"cannot write the Rerun recording {self.rrd}: it is a folder")
        host, web_port, grpc_port = "", 0, 0
        if web is not None:  # checked before anything starts
            host = str(web[0])
            web_port, grpc_port = web_ports(host, int(web[1]))
        rec = rr.RecordingStream(application_id)
        self._rec = rec
        rec.set_log_time_enabled(False)
        blueprint = self._blueprint()
        sinks: list[Any] = []
        if spawn:
            rr.spawn(port=self.VIEWER_PORT, connect=False, recording=rec)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{self.VIEWER_PORT}/proxy"))
        if web is not None:
            sinks.append(
                _relay_sink()(
                    host,
                    grpc_port,
                    server_memory_limit=self.WEB_MEMORY_LIMIT,
                    cors_allow_origin=[f"http://*:{web_port}"],  # the page, from any host
                )
            )
        try:
            if self.rrd is not None:
                self.rrd.parent.mkdir(parents=True, exist_ok=True)
                sinks.append(rr.FileSink(self.rrd))
            rec.set_sinks(*sinks, default_blueprint=blueprint)
        except (OSError, RuntimeError) as exc:  # rerun reports file errors as RuntimeError
            if web is not None and "listen" in str(exc).lower():  # taken since web_ports()
                raise ValidationError(
                    f"the Rerun web view cannot serve its recording (gRPC) on "
                    f"{host}:{grpc_port}: {exc}"
                ) from None
            if self.rrd is None:
                raise
            raise ValidationError(f"cannot write the Rerun recording {self.rrd}: {exc}") from None
        if web is not None:
            try:
                self.web_viewer = WebViewer(host, web_port, grpc_port)
            except BaseException:
                rec.disconnect()  # the gRPC server goes with it
                raise
            self.web_url = self.web_viewer.url
        self._log_static(terrain, start_xy, goal_xy)

    # ---- helpers ----------------------------------------------------------------------------
    def _vehicle_colour(self, i: int) -> int:
        return _packed(UGV_COLOR if i == 0 else UAV_COLORS[(i - 1) % len(UAV_COLORS)])

    def _slot(self, vehicle: int) -> int:
        """Index of a vehicle id; ids beyond ``names`` get a generated name."""
        v = int(vehicle)
        if v < 0:
            raise ValidationError(f"vehicle id must be >= 0, got {v}")
        while v >= len(self.names):
            k = len(self.names)
            self.names.append(f"vehicle{k}")
            self._paths.append(_entity_part(self.names[-1]))
            self._xy = np.vstack([self._xy, [[0.0, 0.0]]])
            self._seen = np.append(self._seen, False)
            self._active = np.append(self._active, True)
            self._colours = np.append(self._colours, np.uint32(self._vehicle_colour(k)))
            self._trail.append([])
            self._trail_seg.append(0)
            self._trail_styled.append(False)
        return v

    def _view_xy(self, pts: ArrayLike) -> NDArray[np.float32]:
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        u, v = world_to_view(self.grid, p[:, 0], p[:, 1])
        return np.column_stack([u, v]).astype(np.float32)

    def _latlon(self, pts: ArrayLike) -> NDArray[np.float64]:
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        lat, lon = self.grid.world_to_latlon(p[:, 0], p[:, 1])
        return np.column_stack([lat, lon])

    def _circle(self, x: float, y: float, r: float, n: int = 48) -> NDArray[np.float64]:
        a = np.linspace(0.0, 2.0 * math.pi, n + 1)
        return np.column_stack([x + r * np.cos(a), y + r * np.sin(a)])

    def _set_time(self, now_s: float) -> None:
        assert self._rec is not None
        t = float(now_s)
        if not math.isfinite(t):
            raise ValidationError(f"mission time must be finite, got {now_s!r}")
        self._rec.set_time(TIMELINE, duration=t)

    # ---- static things -----------------------------------------------------------------------
    def _blueprint(self) -> Any:
        import rerun.blueprint as rrb

        g = self.grid
        bounds = rrb.VisualBounds2D(x_range=[0.0, g.width_m], y_range=[0.0, g.height_m])
        overlay = [
            "+ /world/start_goal",
            "+ /world/vehicles",
            "+ /world/trails/**",
            "+ /world/footprints",
            "+ /world/threats",
            "+ /world/no_go",
            "+ /world/ugv_route/**",
            "+ /world/plans/**",
        ]

        def view(name: str, rasters: Sequence[str]) -> Any:
            return rrb.Spatial2DView(
                name=name,
                origin="/world",
                contents=[f"+ /world/{r}" for r in rasters] + overlay,
                visual_bounds=bounds,
            )

        maps = rrb.Tabs(
            view("exposure", ["layers/exposure"]),
            view("entropy", ["layers/entropy"]),
            view("reward", ["layers/reward"]),
            view("ownership", ["terrain", "layers/ownership"]),
            view("terrain", ["terrain"]),
            active_tab=0,
        )
        side = rrb.Vertical(
            rrb.MapView(origin="/map", name="map"),
            rrb.Tabs(
                rrb.TimeSeriesView(origin="/metrics", name="metrics"),
                rrb.TextDocumentView(origin="/legend", name="legend"),
            ),
        )
        return rrb.Blueprint(rrb.Horizontal(maps, side, column_shares=[3, 2]))

    def _log_static(
        self,
        terrain: TerrainMap,
        start_xy: tuple[float, float] | None,
        goal_xy: tuple[float, float] | None,
    ) -> None:
        rec = self._rec
        assert rec is not None
        scale = rr.Transform3D(scale=[self.scale_m, self.scale_m, 1.0])
        # terrain classes
        from gcs.observe.plots import TERRAIN_COLORS  # heavy: matplotlib

        classes = _block_sample(np.asarray(terrain.classes), self.factor)
        pal = _palette([TERRAIN_COLORS[c] for c in TerrainClass])
        rec.log("world/terrain", scale, static=True)
        rec.log(
            "world/terrain",
            rr.EncodedImage(
                contents=_png(classes, pal, transparent=False),
                media_type="image/png",
                draw_order=_Z["terrain"],
            ),
            static=True,
        )
        # layer placement and look (the images themselves come with layers())
        for name in LAYER_NAMES:
            path = f"world/layers/{name}"
            rec.log(path, scale, static=True)
            z = _Z["ownership"] if name == "ownership" else _Z["layers"]
            rec.log(
                path,
                rr.EncodedImage.from_fields(opacity=LAYER_OPACITY[name], draw_order=z),
                static=True,
            )
        # start / goal
        pts, labels, cols = [], [], []
        for xy, label, colour in ((start_xy, "start", START_COLOR), (goal_xy, "goal", GOAL_COLOR)):
            if xy is not None:
                pts.append((float(xy[0]), float(xy[1])))
                labels.append(label)
                cols.append(_packed(colour))
        if pts:
            rec.log(
                "world/start_goal",
                rr.Points2D(
                    self._view_xy(pts),
                    colors=np.array(cols, dtype=np.uint32),
                    labels=labels,
                    radii=rr.Radius.ui_points(7.0),
                    show_labels=True,
                    draw_order=_Z["start_goal"],
                ),
                static=True,
            )
            rec.log(
                "map/start_goal",
                rr.GeoPoints(
                    lat_lon=self._latlon(pts),
                    colors=np.array(cols, dtype=np.uint32),
                    radii=rr.Radius.ui_points(7.0),
                ),
                static=True,
            )
        # grid outline on the map
        x0, y0, x1, y1 = self.grid.bounds_xy
        edge = np.linspace(0.0, 1.0, 9)
        ring = np.concatenate(
            [
                np.column_stack([x0 + (x1 - x0) * edge, np.full(9, y1)]),
                np.column_stack([np.full(9, x1), y1 - (y1 - y0) * edge]),
                np.column_stack([x1 - (x1 - x0) * edge, np.full(9, y0)]),
                np.column_stack([np.full(9, x0), y0 + (y1 - y0) * edge]),
            ]
        )
        rec.log(
            "map/area",
            rr.GeoLineStrings(
                lat_lon=[self._latlon(ring)],
                colors=[_packed("#404040")],
                radii=rr.Radius.ui_points(1.0),
            ),
            static=True,
        )
        # styles of the per-step entities (their data comes with step())
        rec.log(
            "world/vehicles",
            rr.Points2D.from_fields(
                radii=rr.Radius.ui_points(6.0), show_labels=True, draw_order=_Z["vehicles"]
            ),
            static=True,
        )
        rec.log(
            "map/vehicles", rr.GeoPoints.from_fields(radii=rr.Radius.ui_points(6.0)), static=True
        )
        rec.log(
            "world/footprints",
            rr.Points2D.from_fields(draw_order=_Z["footprints"]),
            static=True,
        )
        for name, colour, width in (("threats", THREAT_COLOR, 1.5), ("no_go", NO_GO_COLOR, 2.0)):
            colors, radii = [_packed(colour)], rr.Radius.ui_points(width)
            rec.log(
                f"world/{name}",
                rr.LineStrips2D.from_fields(
                    colors=colors, radii=radii, show_labels=True, draw_order=_Z[name]
                ),
                static=True,
            )
            geo = rr.GeoLineStrings.from_fields(colors=colors, radii=radii)
            rec.log(f"map/{name}", geo, static=True)
        ugv = [_packed(UGV_COLOR)]
        rec.log(
            "world/ugv_route",
            rr.LineStrips2D.from_fields(
                colors=ugv, radii=rr.Radius.ui_points(2.0), draw_order=_Z["route"]
            ),
            static=True,
        )
        rec.log(
            "world/ugv_route/waypoints",
            rr.Points2D.from_fields(
                colors=ugv, radii=rr.Radius.ui_points(2.5), draw_order=_Z["route"]
            ),
            static=True,
        )
        rec.log(
            "map/ugv_route",
            rr.GeoLineStrings.from_fields(colors=ugv, radii=rr.Radius.ui_points(2.0)),
            static=True,
        )
        for i in range(1, len(self.names)):
            self._style_plan(i)
        rec.log("legend", rr.TextDocument(self._legend(), media_type="text/markdown"), static=True)

    def _style_plan(self, i: int) -> None:
        assert self._rec is not None
        self._plans_styled.add(i)
        col = [int(self._colours[i])]
        self._rec.log(
            f"world/plans/{self._paths[i]}",
            rr.LineStrips2D.from_fields(
                colors=col, radii=rr.Radius.ui_points(1.0), draw_order=_Z["plans"]
            ),
            static=True,
        )
        self._rec.log(
            f"map/plans/{self._paths[i]}",
            rr.GeoLineStrings.from_fields(colors=col, radii=rr.Radius.ui_points(1.0)),
            static=True,
        )

    def _legend(self) -> str:
        from gcs.observe.plots import TERRAIN_COLORS  # heavy: matplotlib

        lines = ["### Vehicles", ""]
        for i, name in enumerate(self.names):
            colour = UGV_COLOR if i == 0 else UAV_COLORS[(i - 1) % len(UAV_COLORS)]
            lines.append(f"- `{colour}` {name}" + (" (UGV)" if i == 0 else f" (UAV {i})"))
        lines += [
            "",
            f"- `{THREAT_COLOR}` threat zones, `{NO_GO_COLOR}` no-go areas, `{LOST_COLOR}` lost "
            "vehicles",
            "",
        ]
        lines += ["### Terrain", ""]
        lines += [f"- `{TERRAIN_COLORS[c]}` {c.key}" for c in TerrainClass]
        lines += [
            "",
            "### Layers",
            "",
            "- exposure: lambda_risk, magma, log scale (range in the entity's value_min/max)",
            "- entropy: coverage entropy [bits], viridis, 0..1",
            "- reward: reward map, cividis, 0..max",
            "- ownership: owning UAV in that UAV's colour, none transparent",
            "",
            "Map space: metres east (x) and south (y) of the grid's north-west corner.",
        ]
        return "\n".join(lines)

    # ---- per step -----------------------------------------------------------------------------
    def step(self, input_record: Mapping[str, Any], output_record: Mapping[str, Any]) -> None:
        """Log one controller step from its input and output records (:mod:`gcs.records`)."""
        if self._rec is None or self._closed:
            return
        try:
            self._step(input_record, output_record)
        except (KeyError, TypeError, IndexError) as exc:
            raise ValidationError(
                f"bad controller record for the view ({type(exc).__name__}: {exc})"
            ) from None

    def _step(self, inp: Mapping[str, Any], out: Mapping[str, Any]) -> None:
        rec = self._rec
        assert rec is not None
        now = float(inp["now_s"])
        self._set_time(now)
        self.steps += 1
        tel = inp["telemetry"]
        went_lost: list[int] = []
        for t in tel:
            i = self._slot(t["vehicle"])
            x, y = float(t["x_m"]), float(t["y_m"])
            self._xy[i, 0] = x - self.grid.origin_x_m
            self._xy[i, 1] = self.grid.origin_y_m - y
            self._seen[i] = True
            active = bool(t.get("active", True))
            if self._active[i] and not active:
                went_lost.append(i)
            self._active[i] = active
        seen = np.flatnonzero(self._seen)
        if seen.size:
            key = (self._seen.tobytes(), self._active.tobytes())
            pos = self._xy[seen].astype(np.float32)
            if key != self._style_key:
                self._style_key = key
                cols = np.where(
                    self._active[seen], self._colours[seen], np.uint32(_packed(LOST_COLOR))
                ).astype(np.uint32)
                labels = [self.names[i] + ("" if self._active[i] else " (lost)") for i in seen]
                rec.log(
                    "world/vehicles",
                    rr.Points2D.from_fields(positions=pos, colors=cols, labels=labels),
                )
                rec.log(
                    "map/vehicles",
                    rr.GeoPoints.from_fields(positions=self._geo(seen), colors=cols),
                )
                self._last_geo_s = now
            else:
                rec.log("world/vehicles", rr.Points2D.from_fields(positions=pos))
                if now - self._last_geo_s >= self.GEO_PERIOD_S - 1e-9:
                    rec.log("map/vehicles", rr.GeoPoints.from_fields(positions=self._geo(seen)))
                    self._last_geo_s = now
            for t in tel:
                i = int(t["vehicle"])
                if self._active[i]:
                    self._grow_trail(i)
        for i in went_lost:
            rec.log(f"world/plans/{self._paths[i]}", rr.Clear(recursive=False))
            rec.log(f"map/plans/{self._paths[i]}", rr.Clear(recursive=False))
        self._log_operator(inp.get("operator") or (), out.get("operator") or ())
        self._log_observations(inp.get("observations") or ())
        ugv = out.get("ugv")
        if ugv is not None:
            self._log_route(ugv)
        for cmd in out.get("uavs") or ():
            self._log_plan(cmd)

    def _geo(self, slots: NDArray[np.intp]) -> NDArray[np.float64]:
        x, y = view_to_world(self.grid, self._xy[slots, 0], self._xy[slots, 1])
        lat, lon = self.grid.world_to_latlon(x, y)
        return np.column_stack([lat, lon])

    def _grow_trail(self, i: int) -> None:
        rec = self._rec
        assert rec is not None
        u, v = float(self._xy[i, 0]), float(self._xy[i, 1])
        seg = self._trail[i]
        if seg:
            lu, lv = seg[-1]
            if (u - lu) ** 2 + (v - lv) ** 2 < self.TRAIL_STEP_M**2:
                return
        seg.append((u, v))
        if len(seg) < 2:
            return
        path = f"world/trails/{self._paths[i]}/{self._trail_seg[i]}"
        if not self._trail_styled[i]:
            rec.log(
                path,
                rr.LineStrips2D.from_fields(
                    colors=[int(self._colours[i])],
                    radii=rr.Radius.ui_points(1.0),
                    draw_order=_Z["trails"],
                ),
                static=True,
            )
            self._trail_styled[i] = True
        rec.log(path, rr.LineStrips2D.from_fields(strips=np.array([seg], dtype=np.float32)))
        if len(seg) >= self.TRAIL_SEGMENT_POINTS:  # freeze it; the next starts where it ended
            self._trail[i] = [seg[-1]]
            self._trail_seg[i] += 1
            self._trail_styled[i] = False

    def _log_observations(self, observations: Sequence[Mapping[str, Any]]) -> None:
        rec = self._rec
        assert rec is not None
        if not observations:
            return
        centres, radii, cols = [], [], []
        changed = False
        for o in observations:
            centres.append((float(o["x_m"]), float(o["y_m"])))
            radii.append(float(o["radius_m"]))
            i = self._slot(o["uav"])
            cols.append((int(self._colours[i]) & 0xFFFFFF00) | 0x30)
            for t in o.get("threats") or ():
                tid = int(t["threat_id"])
                geom = (
                    float(t["x_m"]),
                    float(t["y_m"]),
                    float(t["radius_m"]),
                    float(t["multiplier"]),
                )
                if self._threats.get(tid) != geom:
                    self._threats[tid] = geom
                    changed = True
        rec.log(
            "world/footprints",
            rr.Points2D.from_fields(
                positions=self._view_xy(centres),
                radii=np.array(radii, dtype=np.float32),  # scene units: metres
                colors=np.array(cols, dtype=np.uint32),
            ),
        )
        if changed:
            self._draw_threats()

    def _draw_threats(self) -> None:
        ids = sorted(self._threats)
        rings = [self._circle(*self._threats[k][:3]) for k in ids]
        self._draw_rings("threats", rings, [f"T{k} x{self._threats[k][3]:g}" for k in ids])

    def _draw_rings(
        self, name: str, rings: Sequence[NDArray[np.float64]], labels: Sequence[str]
    ) -> None:
        """Closed world-metre rings on ``world/<name>`` (labelled) and ``map/<name>``; none
        clears both."""
        rec = self._rec
        assert rec is not None
        if not rings:
            rec.log(f"world/{name}", rr.Clear(recursive=False))
            rec.log(f"map/{name}", rr.Clear(recursive=False))
            return
        rec.log(
            f"world/{name}",
            rr.LineStrips2D.from_fields(
                strips=[self._view_xy(r) for r in rings], labels=list(labels)
            ),
        )
        rec.log(
            f"map/{name}",
            rr.GeoLineStrings.from_fields(line_strings=[self._latlon(r) for r in rings]),
        )

    def _log_operator(
        self, inputs: Sequence[Mapping[str, Any]], outcomes: Sequence[Mapping[str, Any]]
    ) -> None:
        """The operator's applied threat reports and no-go areas (refused ones draw nothing)."""
        applied = {int(o["input_id"]) for o in outcomes if o["applied"]}
        threats = no_go = False
        for i in inputs:
            if int(i["input_id"]) not in applied:
                continue
            kind = i["kind"]
            if kind == "report_threat":
                self._reported += 1
                self._threats[-self._reported] = (
                    float(i["x_m"]),
                    float(i["y_m"]),
                    float(i["radius_m"]),
                    float(i["multiplier"]),
                )
                threats = True
            elif kind == "add_no_go":
                poly = i.get("polygon_xy") or ()
                if poly:
                    ring = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
                    ring = np.vstack([ring, ring[:1]])
                else:
                    ring = self._circle(float(i["x_m"]), float(i["y_m"]), float(i["radius_m"]))
                self._no_go[str(i["name"])] = ring
                no_go = True
            elif kind == "remove_no_go":
                no_go = self._no_go.pop(str(i["name"]), None) is not None or no_go
        if threats:
            self._draw_threats()
        if no_go:
            names = sorted(self._no_go)
            self._draw_rings("no_go", [self._no_go[n] for n in names], names)

    def _log_route(self, ugv: Mapping[str, Any]) -> None:
        rec = self._rec
        assert rec is not None
        wps = np.asarray(ugv["waypoints_xy"], dtype=np.float64).reshape(-1, 2)
        if len(wps) == 0:
            rec.log("world/ugv_route", rr.Clear(recursive=True))
            rec.log("map/ugv_route", rr.Clear(recursive=True))
            return
        view = self._view_xy(wps)
        rec.log(
            "world/ugv_route",
            rr.LineStrips2D.from_fields(
                strips=view[None], labels=[f"route v{int(ugv['version'])}"]
            ),
        )
        rec.log("world/ugv_route/waypoints", rr.Points2D.from_fields(positions=view))
        rec.log("map/ugv_route", rr.GeoLineStrings.from_fields(line_strings=[self._latlon(wps)]))

    def _log_plan(self, cmd: Mapping[str, Any]) -> None:
        rec = self._rec
        assert rec is not None
        i = self._slot(cmd["uav"])
        if i == 0:
            raise ValidationError("a UAV plan names vehicle 0, the UGV")
        wps = np.asarray(cmd["waypoints_xyz"], dtype=np.float64).reshape(-1, 3)[:, :2]
        if self._seen[i]:  # the plan starts where the UAV is
            here = np.array(view_to_world(self.grid, self._xy[i, 0], self._xy[i, 1])).reshape(1, 2)
            wps = np.vstack([here, wps])
        path = self._paths[i]
        if len(wps) < 2:
            rec.log(f"world/plans/{path}", rr.Clear(recursive=False))
            rec.log(f"map/plans/{path}", rr.Clear(recursive=False))
            return
        if i not in self._plans_styled:
            self._style_plan(i)
        rec.log(f"world/plans/{path}", rr.LineStrips2D.from_fields(strips=self._view_xy(wps)[None]))
        rec.log(
            f"map/plans/{path}", rr.GeoLineStrings.from_fields(line_strings=[self._latlon(wps)])
        )

    # ---- layers and metrics ---------------------------------------------------------------------
    def layers(self, now_s: float, layers: Mapping[str, ArrayLike]) -> None:
        """Log belief layers (2D arrays of the grid's shape): any of ``exposure`` (lambda_risk,
        log colour scale), ``entropy``, ``reward``, ``ownership`` (owning UAV index per cell,
        -1 none). Everything is checked before anything is logged."""
        arrays: dict[str, NDArray[Any]] = {}
        for name, values in layers.items():
            if name not in LAYER_NAMES:
                raise ValidationError(
                    f"unknown view layer {name!r} (known: {', '.join(LAYER_NAMES)})"
                )
            a = np.asarray(values)
            if a.shape != self.grid.shape:
                raise ValidationError(
                    f"view layer {name!r} has shape {a.shape}, the grid is {self.grid.shape}"
                )
            if a.dtype.kind not in "biuf":
                raise ValidationError(f"view layer {name!r} must be numeric, got {a.dtype}")
            arrays[name] = a
        if self._rec is None or self._closed or not arrays:
            return
        self._set_time(now_s)
        for name, a in arrays.items():
            idx, lo, hi = colour_index(name, a, self.factor)
            png = _png(idx, self._layer_palette(name), transparent=True)
            if self._last_layer.get(name) == (png, lo, hi):
                continue  # unchanged since the last call: the viewer keeps showing that one
            self._last_layer[name] = (png, lo, hi)
            path = f"world/layers/{name}"
            self._rec.log(path, rr.EncodedImage(contents=png, media_type="image/png"))
            self._rec.log(
                path,
                rr.AnyValues(
                    value_min=float(lo),
                    value_max=float(hi),
                    scale="log" if name == "exposure" else "linear",
                ),
            )

    def _layer_palette(self, name: str) -> NDArray[np.uint8]:
        pal = self._palettes.get(name)
        if pal is None:
            if name == "ownership":  # owner k is UAV k, vehicle k + 1: its colour
                pal = _palette([UAV_COLORS[k % len(UAV_COLORS)] for k in range(255)])
            else:
                pal = _cmap_palette(LAYER_CMAPS[name])
            self._palettes[name] = pal
        return pal

    def scalars(self, now_s: float, values: Mapping[str, float]) -> None:
        """Log time series under ``metrics/<name>`` (``/`` in a name nests)."""
        checked: list[tuple[str, float]] = []
        for name, value in values.items():
            parts = [p for p in str(name).split("/") if p]
            if not parts:
                raise ValidationError(f"metric name must not be empty, got {name!r}")
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValidationError(f"metric {name!r} must be a number, got {value!r}") from None
            checked.append(("metrics/" + "/".join(_entity_part(p) for p in parts), v))
        if self._rec is None or self._closed or not checked:
            return
        self._set_time(now_s)
        for path, v in checked:
            self._rec.log(path, rr.Scalars(v))

    # ---- lifetime ------------------------------------------------------------------------------
    def close(self) -> None:
        """Flush everything and close the recording (the .rrd is complete afterwards), stop
        the web viewer's servers (their ports are free afterwards).

        A viewer that went away (closed by its user, never started) does not make this fail:
        the flush gives up after FLUSH_TIMEOUT_S, says so in the log, and the file is still
        closed properly."""
        if self._closed:
            return
        self._closed = True
        if self._rec is None:
            return
        try:
            try:
                self._rec.flush(timeout_sec=self.FLUSH_TIMEOUT_S)
            except RuntimeError as exc:  # rerun reports an unreachable viewer this way
                _log.warning("Rerun view: could not flush everything to the viewer: %s", exc)
            self._rec.disconnect()  # closes the file, stops the gRPC server
        finally:
            if self.web_viewer is not None:
                self.web_viewer.close()

    def __enter__(self) -> MissionView:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
