"""ArduPilot SITL (software in the loop) as Outrider's vehicles: find the binaries, start one
real autopilot per vehicle, stop them all.

``outrider sitl --mission missions/ardupilot_sitl.toml --speedup 5`` starts one ArduPilot SITL
process per ``autopilot = "ardupilot"`` vehicle of the mission file (ugv: ``ardurover --model
rover``, fixed_wing: ``arduplane --model plane``, multicopter: ``arducopter --model quad``),
each at the vehicle's home with its sysid, on the instance whose SERIAL0 is the vehicle's
endpoint (``tcp:127.0.0.1:5760 + 10 * I``). It prints one line per instance, then ``READY
{json}``, and runs until Ctrl-C / SIGTERM; an instance that dies is an error (its log tail is
printed). Connect ``outrider gcs --mission ...`` (or any MAVLink GCS) to the endpoints.

What the binaries do (the README beside them, e.g. ../shared/sitl/README.md):

- instance ``I`` serves SERIAL0 on TCP ``5760 + 10 I`` as ``tcp:0:wait``: the autopilot does not
  boot until a client connects there, and that port takes one client. SERIAL1 and SERIAL2
  (``5762 + 10 I``, ``5763 + 10 I``) listen once SERIAL0's client came; SITL also binds UDP
  ``5501 + 10 I`` (RC input). So readiness is read from ``/proc`` (a LISTEN socket of the
  process on the port), never by connecting, which would take the one client's place.
- a booted instance exits when the process that started it is gone; one that still waits for
  its SERIAL0 client does not, so each instance also gets ``PR_SET_PDEATHSIG`` (Linux): it is
  killed when the thread that started it ends. Start instances from a thread that outlives
  them (the main thread, as the CLI and the tests do).
- ``eeprom.bin`` (parameters, the mission) and ``logs/`` go to the working directory: each
  instance gets its own (a temporary one, removed on stop, unless ``workdir`` is given).

Binaries: ``$OUTRIDER_SITL_DIR`` when set (then only there), else ``../shared/sitl`` next to the
repository (the parent of this package's directory), else ``../shared/sitl`` from the current
directory (:func:`find_sitl_dir`). ``instance=None`` picks a free instance from
:data:`AUTO_FIRST_INSTANCE` up (its TCP and UDP ports free, plus a lock file per instance in
the temporary directory, so parallel tests and ``outrider sim`` on 5760-5790 never collide).

docs/ardupilot_sitl.md has what this ArduPilot stores of a mission and when it is ready to arm.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.clock import WallClock
from planners.errors import OutriderError

__all__ = [
    "AUTO_FIRST_INSTANCE",
    "SITL_DIR_ENV",
    "VEHICLES",
    "SitlError",
    "SitlFleet",
    "SitlInstance",
    "SitlVehicle",
    "find_sitl_dir",
    "instance_for_endpoint",
    "require_sitl_dir",
    "serial_port",
    "sitl_dir_candidates",
    "sitl_vehicle",
]

log = logging.getLogger(__name__)

SITL_DIR_ENV = "OUTRIDER_SITL_DIR"
BASE_PORT = 5760  # SERIAL0 of instance 0
PORT_STRIDE = 10  # ports per instance
SERIAL_OFFSETS = {0: 0, 1: 2, 2: 3}  # SERIALn's TCP port - (BASE_PORT + PORT_STRIDE * I)
RC_UDP_BASE = 5501  # SITL's RC input, UDP 5501 + 10 I
AUTO_FIRST_INSTANCE = 10  # instance=None: 5860 and up, clear of 5760-5790 (instances 0-3)
AUTO_LAST_INSTANCE = 299  # ... up to tcp 8753 (and udp 8491)
DEFAULT_HOME = (49.5133375, 11.2688444, 300.0, 0.0)  # missions/ardupilot_sitl.toml's rover
_LOOPBACK = re.compile(r"^(localhost|127\.\d{1,3}\.\d{1,3}\.\d{1,3})$")


class SitlError(OutriderError, RuntimeError):
    """SITL cannot be found, started or kept running; the message says why (with the
    instance's log tail when it started)."""


@dataclass(frozen=True)
class SitlVehicle:
    """How one Outrider vehicle type runs in SITL: binary, ``--model`` and default params."""

    kind: str  # ugv | fixed_wing | multicopter (gcs.mission.TYPES)
    binary: str
    model: str
    defaults: str  # parameter file next to the binaries
    mav_type: int  # HEARTBEAT.type it reports (MAV_TYPE)


VEHICLES: dict[str, SitlVehicle] = {
    "ugv": SitlVehicle("ugv", "ardurover", "rover", "rover.parm", 10),  # GROUND_ROVER
    "fixed_wing": SitlVehicle("fixed_wing", "arduplane", "plane", "plane.parm", 1),  # FIXED_WING
    "multicopter": SitlVehicle("multicopter", "arducopter", "quad", "copter.parm", 2),  # QUADROTOR
}
_ALIASES = {
    "rover": "ugv",
    "plane": "fixed_wing",
    "multirotor": "multicopter",
    "copter": "multicopter",
    "quad": "multicopter",
}


def sitl_vehicle(kind: str) -> SitlVehicle:
    """The SITL build of a vehicle type (``ugv``, ``fixed_wing``, ``multicopter``; also
    ``rover``, ``plane``, ``copter``, ``multirotor``, ``quad``)."""
    key = _ALIASES.get(kind, kind)
    if key not in VEHICLES:
        known = ", ".join([*VEHICLES, *_ALIASES])
        raise SitlError(f"no SITL vehicle for type {kind!r} (known: {known})")
    return VEHICLES[key]


# ---- where the binaries are ---------------------------------------------------------------


def _repo_root() -> Path:
    return Path(__file__).resolve().parent.parent


def sitl_dir_candidates() -> list[tuple[str, Path]]:
    """Where :func:`find_sitl_dir` looks, in order, each with how it was chosen."""
    env = os.environ.get(SITL_DIR_ENV)
    if env:
        return [(f"${SITL_DIR_ENV}", Path(env).expanduser())]
    return [
        ("the repository's ../shared/sitl", _repo_root().parent / "shared" / "sitl"),
        ("../shared/sitl from the current directory", Path.cwd().parent / "shared" / "sitl"),
    ]


def _has_binaries(d: Path) -> bool:
    return any(os.access(d / v.binary, os.X_OK) for v in VEHICLES.values())


def find_sitl_dir() -> Path | None:
    """The directory of the ArduPilot SITL binaries (one of ``ardurover``, ``arduplane``,
    ``arducopter`` executable there), or None: ``$OUTRIDER_SITL_DIR`` when set (only there),
    else ``../shared/sitl`` beside the repository, else ``../shared/sitl`` from the cwd."""
    for _how, d in sitl_dir_candidates():
        if d.is_dir() and _has_binaries(d):
            return d.resolve()
    return None


def require_sitl_dir() -> Path:
    """:func:`find_sitl_dir`, or a :class:`SitlError` naming every place tried."""
    d = find_sitl_dir()
    if d is not None:
        return d
    tried = "; ".join(f"{how}: {p}" for how, p in sitl_dir_candidates())
    hint = "" if os.environ.get(SITL_DIR_ENV) else f" (or set ${SITL_DIR_ENV})"
    raise SitlError(
        f"ArduPilot SITL binaries (ardurover, arduplane, arducopter) not found; tried {tried}{hint}"
    )


# ---- ports and instance numbers -----------------------------------------------------------


def serial_port(instance: int, serial: int = 0) -> int:
    """The TCP port of SERIAL0/1/2 of SITL instance ``instance``."""
    return BASE_PORT + PORT_STRIDE * instance + SERIAL_OFFSETS[serial]


def instance_for_endpoint(endpoint: str) -> int:
    """The SITL instance whose SERIAL0 is ``endpoint`` (``tcp:127.0.0.1:5770`` -> 1)."""
    m = re.match(r"^(\w+):([^:]*):(\d+)$", endpoint)
    why = None
    if m is None or m[1] != "tcp":
        why = "it is not a tcp endpoint"
    elif not _LOOPBACK.match(m[2]):
        why = f"{m[2] or 'an empty host'} is not the loopback address"
    else:
        port = int(m[3])
        if port < BASE_PORT or (port - BASE_PORT) % PORT_STRIDE:
            why = f"port {port} is not {BASE_PORT} + {PORT_STRIDE} * instance"
        elif serial_port((port - BASE_PORT) // PORT_STRIDE, 2) > 65535:
            why = f"port {port} is too high"
        else:
            return (port - BASE_PORT) // PORT_STRIDE
    raise SitlError(
        f"endpoint {endpoint!r} cannot be an ArduPilot SITL instance: {why} (SITL instance I "
        f"serves SERIAL0 on tcp:127.0.0.1:{BASE_PORT + 0}+{PORT_STRIDE}*I, e.g. "
        f"tcp:127.0.0.1:{BASE_PORT + PORT_STRIDE})"
    )


def _instance_ports(instance: int) -> list[tuple[int, int]]:
    base = BASE_PORT + PORT_STRIDE * instance
    tcp = [(socket.SOCK_STREAM, base + k) for k in range(4)]
    return [*tcp, (socket.SOCK_DGRAM, RC_UDP_BASE + PORT_STRIDE * instance)]


def _busy_ports(instance: int) -> list[str]:
    """The ports of ``instance`` something else holds (``tcp 5760``, ``udp 5501``)."""
    busy = []
    for kind, port in _instance_ports(instance):
        with socket.socket(socket.AF_INET, kind) as s:
            if kind == socket.SOCK_STREAM:
                # as SITL binds: TIME_WAIT leftovers of a previous run do not count
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                busy.append(f"{'tcp' if kind == socket.SOCK_STREAM else 'udp'} {port}")
    return busy


class _InstanceLock:
    """An exclusive lock on an instance number among Outrider processes (a ``flock``ed file
    in the temporary directory), held while the instance runs."""

    def __init__(self, instance: int) -> None:
        import fcntl

        self.instance = instance
        self.path = Path(tempfile.gettempdir()) / f"outrider-sitl-{instance}.lock"
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None


def _reserve(instance: int | None) -> _InstanceLock:
    if instance is not None:
        if not 0 <= instance or serial_port(instance, 2) > 65535:
            raise SitlError(f"SITL instance {instance} is out of range")
        try:
            lock = _InstanceLock(instance)
        except OSError:
            raise SitlError(
                f"SITL instance {instance} is in use by another Outrider process"
            ) from None
        busy = _busy_ports(instance)
        if busy:
            lock.release()
            raise SitlError(
                f"SITL instance {instance} needs ports in use ({', '.join(busy)}): another "
                "SITL, `outrider sim` or another program listens there"
            )
        return lock
    for i in range(AUTO_FIRST_INSTANCE, AUTO_LAST_INSTANCE + 1):
        try:
            lock = _InstanceLock(i)
        except OSError:
            continue
        if not _busy_ports(i):
            return lock
        lock.release()
    raise SitlError(
        f"no free SITL instance in {AUTO_FIRST_INSTANCE}..{AUTO_LAST_INSTANCE} (all ports taken)"
    )


# ---- is the port listening (without connecting) -------------------------------------------


def _listen_inodes(port: int) -> set[str] | None:
    """Socket inodes in LISTEN state on TCP ``port`` (IPv4 and IPv6), None without /proc."""
    found: set[str] = set()
    seen_table = False
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table) as f:
                lines = f.readlines()[1:]
        except OSError:
            continue
        seen_table = True
        for line in lines:
            fields = line.split()
            if len(fields) < 10 or fields[3] != "0A":  # 0A: TCP_LISTEN
                continue
            if int(fields[1].rsplit(":", 1)[1], 16) == port:
                found.add(fields[9])
    return found if seen_table else None


def _pid_socket_inodes(pid: int) -> set[str]:
    inodes: set[str] = set()
    fd_dir = f"/proc/{pid}/fd"
    try:
        names = os.listdir(fd_dir)
    except OSError:
        return inodes
    for name in names:
        try:
            target = os.readlink(f"{fd_dir}/{name}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def _pid_listens(pid: int, port: int, log_path: Path) -> bool:
    """Whether process ``pid`` has a LISTEN socket on TCP ``port`` (from /proc; where there
    is none, from SITL's own "SERIAL0 on TCP port N" line in its log)."""
    listening = _listen_inodes(port)
    if listening is None:
        return f"on TCP port {port}" in _tail(log_path, 8192)
    return bool(listening & _pid_socket_inodes(pid))


def _tail(path: Path, nbytes: int = 4096) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - nbytes))
            return f.read().decode("utf-8", "replace")
    except OSError:
        return ""


# ---- the processes --------------------------------------------------------------------------


def _die_with_parent_hook() -> Callable[[], None] | None:
    """A ``preexec_fn`` setting ``PR_SET_PDEATHSIG(SIGKILL)`` (Linux; None elsewhere). libc's
    ``prctl`` is looked up here, in the parent: the child only calls it (no imports between
    fork and exec)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None

    def hook() -> None:  # pragma: no cover - runs in the child between fork and exec
        prctl(1, signal.SIGKILL, 0, 0, 0)  # 1: PR_SET_PDEATHSIG

    return hook


_LIVE: set[SitlInstance] = set()  # started and not yet stopped (stopped at exit)


@atexit.register
def _stop_all_at_exit() -> None:
    for inst in list(_LIVE):
        with contextlib.suppress(Exception):
            inst.stop()


class SitlInstance:
    """One ArduPilot SITL process (a context manager: ``with SitlInstance("ugv") as s``).

    kind : vehicle type (:func:`sitl_vehicle`): ``ugv``, ``fixed_wing``, ``multicopter``...
    sysid : MAV_SYSID (``--sysid``).
    home : ``(lat, lon[, alt_m[, heading_deg]])``; alt defaults to 300 m, heading to 0.
    instance : ``-I`` (ports 5760+10I...); None picks a free one from AUTO_FIRST_INSTANCE.
    speedup : ``--speedup`` (SIM_SPEEDUP); keep it modest on a loaded machine.
    workdir : its working directory (eeprom.bin, logs/, sitl.log), kept; None: a temporary
        one, removed on :meth:`stop`.
    wipe : start from a fresh eeprom (``-w``), for a reused ``workdir``.
    defaults : parameter files (``--defaults``); None: the binaries' ``<vehicle>.parm``.
    start_timeout_s : how long :meth:`start` waits for SERIAL0 to listen.
    stop_grace_s : SIGTERM, then SIGKILL after this long.

    :meth:`start` returns once SERIAL0 listens (the autopilot boots when a client connects
    there; :attr:`serial0` is that endpoint). Errors are :class:`SitlError` with the tail of
    the instance's output.
    """

    def __init__(
        self,
        kind: str = "ugv",
        *,
        sysid: int = 1,
        home: Sequence[float] = DEFAULT_HOME,
        instance: int | None = None,
        speedup: float = 1.0,
        workdir: str | Path | None = None,
        name: str | None = None,
        wipe: bool = False,
        defaults: Sequence[str | Path] | None = None,
        extra_args: Sequence[str] = (),
        sitl_dir: str | Path | None = None,
        start_timeout_s: float = 60.0,
        stop_grace_s: float = 5.0,
    ) -> None:
        self.vehicle = sitl_vehicle(kind)
        if not 1 <= sysid <= 255:
            raise SitlError(f"sysid {sysid} is not in 1..255")
        if not 2 <= len(home) <= 4:
            raise SitlError(f"home must be (lat, lon[, alt[, heading]]), got {tuple(home)}")
        full = [*home, *DEFAULT_HOME[len(home) :]]
        self.home = (float(full[0]), float(full[1]), float(full[2]), float(full[3]))
        if not (speedup > 0 and speedup < 1e4):
            raise SitlError(f"speedup {speedup} is not in (0, 10000)")
        self.kind = self.vehicle.kind
        self.sysid = sysid
        self.speedup = float(speedup)
        self.name = name or f"{self.vehicle.model}{sysid}"
        self.wipe = wipe
        self.extra_args = tuple(extra_args)
        self.start_timeout_s = start_timeout_s
        self.stop_grace_s = stop_grace_s
        self._requested_instance = instance
        self._sitl_dir = Path(sitl_dir) if sitl_dir is not None else None
        self._defaults = None if defaults is None else tuple(Path(p) for p in defaults)
        self._workdir_arg = Path(workdir) if workdir is not None else None
        self._lock: _InstanceLock | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._owns_workdir = False
        self.workdir: Path | None = None
        self.instance: int | None = instance
        self.returncode: int | None = None

    # -- what it serves
    def endpoint(self, serial: int = 0) -> str:
        """``tcp:127.0.0.1:PORT`` of SERIAL0/1/2 (mavutil spelling)."""
        if self.instance is None:
            raise SitlError(f"{self.name}: not started (no instance number yet)")
        return f"tcp:127.0.0.1:{serial_port(self.instance, serial)}"

    @property
    def serial0(self) -> str:
        return self.endpoint(0)

    @property
    def serial1(self) -> str:
        return self.endpoint(1)

    @property
    def serial2(self) -> str:
        return self.endpoint(2)

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def binary(self) -> Path:
        return (self._sitl_dir or require_sitl_dir()) / self.vehicle.binary

    @property
    def log_path(self) -> Path | None:
        return None if self.workdir is None else self.workdir / "sitl.log"

    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def log_tail(self, lines: int = 20) -> str:
        """The last ``lines`` lines of the instance's stdout and stderr."""
        if self.log_path is None:
            return ""
        text = _tail(self.log_path, 16384).splitlines()
        return "\n".join(text[-lines:])

    def command(self) -> list[str]:
        """The command line (valid once the instance number is chosen)."""
        sitl_dir = self._sitl_dir or require_sitl_dir()
        defaults = self._defaults or (sitl_dir / self.vehicle.defaults,)
        lat, lon, alt, hdg = self.home
        cmd = [
            str(sitl_dir / self.vehicle.binary),
            "--model", self.vehicle.model,
            "-I", str(self.instance),
            "--sysid", str(self.sysid),
            "--home", f"{lat:.7f},{lon:.7f},{alt:g},{hdg:g}",
            "--defaults", ",".join(str(Path(p).resolve()) for p in defaults),
            "--speedup", f"{self.speedup:g}",
        ]  # fmt: skip
        if self.wipe:
            cmd.append("-w")
        return [*cmd, *self.extra_args]

    def describe(self) -> str:
        """One line: name, binary, instance, sysid, endpoints, pid, workdir."""
        return (
            f"{self.name}: {self.vehicle.binary} --model {self.vehicle.model} "
            f"instance {self.instance} sysid {self.sysid} "
            f"SERIAL0 {self.serial0} SERIAL1 {self.serial1} SERIAL2 {self.serial2} "
            f"pid {self.pid} workdir {self.workdir}"
        )

    # -- life cycle
    def start(self) -> SitlInstance:
        """Start the process and wait until its SERIAL0 listens (see the class docstring)."""
        if self._proc is not None:
            raise SitlError(f"{self.name}: already started")
        try:
            self._start()
        except BaseException:
            self.stop()
            raise
        return self

    def _start(self) -> None:
        sitl_dir = self._sitl_dir or require_sitl_dir()
        binary = sitl_dir / self.vehicle.binary
        if not os.access(binary, os.X_OK):
            raise SitlError(f"{self.name}: {binary} is missing or not executable")
        self._sitl_dir = sitl_dir
        self._lock = _reserve(self._requested_instance)
        self.instance = self._lock.instance
        if self._workdir_arg is None:
            self.workdir = Path(tempfile.mkdtemp(prefix=f"outrider-sitl-{self.name}-"))
            self._owns_workdir = True
        else:
            self.workdir = self._workdir_arg.resolve()
            self.workdir.mkdir(parents=True, exist_ok=True)
        cmd = self.command()
        log.info("%s: %s (in %s)", self.name, " ".join(cmd), self.workdir)
        assert self.log_path is not None
        with open(self.log_path, "wb") as out:
            out.write(("$ " + " ".join(cmd) + "\n").encode())
            out.flush()
            self._proc = subprocess.Popen(
                cmd,
                cwd=self.workdir,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group: stopped as one
                preexec_fn=_die_with_parent_hook(),
            )
        _LIVE.add(self)
        self._wait_listening()

    def listening(self, serial: int = 0) -> bool:
        """Whether SERIAL``serial``'s TCP port listens (without connecting to it: a
        connection would take the port's one client place). SERIAL1 and SERIAL2 listen once
        SERIAL0 has its client and the autopilot booted."""
        if self._proc is None or self.log_path is None or self._proc.poll() is not None:
            return False
        return _pid_listens(self._proc.pid, serial_port(self.instance or 0, serial), self.log_path)

    def _wait_listening(self) -> None:
        assert self._proc is not None and self.log_path is not None
        port = serial_port(self.instance or 0, 0)
        deadline = _Deadline(self.start_timeout_s)
        while True:
            if self._proc.poll() is not None:
                raise SitlError(
                    f"{self.name}: {self.vehicle.binary} exited with status "
                    f"{self._proc.returncode} before listening on tcp {port}; its output "
                    f"ends:\n{self.log_tail()}"
                )
            if _pid_listens(self._proc.pid, port, self.log_path):
                return
            if deadline.passed():
                raise SitlError(
                    f"{self.name}: {self.vehicle.binary} did not listen on tcp {port} within "
                    f"{self.start_timeout_s:g} s; its output ends:\n{self.log_tail()}"
                )
            time.sleep(0.05)

    def check(self) -> None:
        """Raise :class:`SitlError` (with the log tail) if the process has exited."""
        if self._proc is None:
            raise SitlError(f"{self.name}: not started")
        rc = self._proc.poll()
        if rc is not None:
            raise SitlError(
                f"{self.name}: {self.vehicle.binary} (instance {self.instance}) exited with "
                f"status {rc}; its output ends:\n{self.log_tail()}"
            )

    def stop(self) -> int | None:
        """SIGTERM the process group, SIGKILL it after ``stop_grace_s``; release the instance
        number and remove a temporary workdir. Returns the exit status (None: never ran).
        Safe to call more than once."""
        proc, self._proc = self._proc, None
        try:
            if proc is not None:
                if proc.poll() is None:
                    _signal_group(proc.pid, signal.SIGTERM)
                    try:
                        proc.wait(timeout=self.stop_grace_s)
                    except subprocess.TimeoutExpired:
                        _signal_group(proc.pid, signal.SIGKILL)
                        proc.wait()
                _signal_group(proc.pid, signal.SIGKILL)  # anything left in its group
                self.returncode = proc.returncode
        finally:
            _LIVE.discard(self)
            if self._lock is not None:
                self._lock.release()
                self._lock = None
            if self._owns_workdir and self.workdir is not None:
                shutil.rmtree(self.workdir, ignore_errors=True)
                self._owns_workdir = False
        return self.returncode

    def __enter__(self) -> SitlInstance:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        state = "running" if self.running() else "stopped"
        return f"SitlInstance({self.name!r}, {self.kind}, instance={self.instance}, {state})"


def _signal_group(pgid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


class _Deadline:
    """Wall-clock deadline (``gcs.clock.WallClock``: the project's one reader of time)."""

    def __init__(self, seconds: float) -> None:
        self._clock = WallClock()
        self.seconds = seconds

    def passed(self) -> bool:
        return self._clock.now() > self.seconds


# ---- a fleet ---------------------------------------------------------------------------------


class SitlFleet:
    """Several :class:`SitlInstance` started and stopped together (a context manager).

    :meth:`start` starts them in order; if one fails, those already started are stopped
    before the error propagates. :meth:`stop` stops all of them, also after errors.
    """

    def __init__(self, instances: Iterable[SitlInstance]) -> None:
        self.instances = list(instances)
        names = [i.name for i in self.instances]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise SitlError(f"two SITL instances are both called {dup[0]!r}")

    @classmethod
    def from_mission(
        cls,
        mission: Any,
        *,
        speedup: float | None = None,
        workdir: str | Path | None = None,
        wipe: bool = False,
        sitl_dir: str | Path | None = None,
        **kwargs: Any,
    ) -> SitlFleet:
        """One instance per ``autopilot = "ardupilot"`` vehicle of a mission (a path or a
        loaded :class:`gcs.mission.MissionFile`): its type, sysid, home (the file's, else the
        simulator's default: the UGV's start, UAVs 60 m east per index), ``home_alt_m``, and
        the instance of its endpoint (:func:`instance_for_endpoint`). ``speedup``: default the
        mission's ``[sim] speedup``. ``workdir``: instance ``name`` runs in ``workdir/name``
        (kept); None: temporary directories."""
        from gcs.mission import MissionFile, load_mission  # heavy: numpy; --help imports sim.sitl

        m = mission if isinstance(mission, MissionFile) else load_mission(mission)
        chosen = [(i, v) for i, v in enumerate(m.vehicles) if v.autopilot == "ardupilot"]
        if not chosen:
            raise m.fail("vehicles", 'no vehicle has autopilot = "ardupilot" (nothing to start)')
        homes: dict[int, tuple[float, float]] = {}
        for i, v in chosen:
            if v.home is not None:
                homes[i] = v.home
        if len(homes) < len(chosen):
            from gcs.worlds import mission_world  # heavy: numpy; --help imports sim.sitl

            world = mission_world(m)
            for i, _v in chosen:
                homes.setdefault(i, world.home_latlon(m, i))
        instances = []
        for i, v in chosen:
            try:
                number = instance_for_endpoint(v.endpoint)
            except SitlError as exc:
                raise m.fail(f"vehicles[{i}].endpoint", str(exc)) from None
            lat, lon = homes[i]
            instances.append(
                SitlInstance(
                    v.type,
                    sysid=v.sysid,
                    home=(lat, lon, v.home_alt_m, 0.0),
                    instance=number,
                    speedup=speedup if speedup is not None else m.speedup,
                    workdir=None if workdir is None else Path(workdir) / v.name,
                    name=v.name,
                    wipe=wipe,
                    sitl_dir=sitl_dir,
                    **kwargs,
                )
            )
        return cls(instances)

    def start(self) -> SitlFleet:
        try:
            for inst in self.instances:
                inst.start()
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        errors = []
        for inst in reversed(self.instances):
            try:
                inst.stop()
            except Exception as exc:  # keep stopping the others
                errors.append(exc)
        if errors:
            raise errors[0]

    def check(self) -> None:
        """Raise :class:`SitlError` (with its log tail) for the first instance that exited."""
        for inst in self.instances:
            inst.check()

    def __getitem__(self, name: str) -> SitlInstance:
        for inst in self.instances:
            if inst.name == name:
                return inst
        raise KeyError(name)

    def __iter__(self) -> Iterator[SitlInstance]:
        return iter(self.instances)

    def __len__(self) -> int:
        return len(self.instances)

    def __enter__(self) -> SitlFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
