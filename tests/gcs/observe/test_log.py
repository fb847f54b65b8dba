"""The MCAP mission log: a lockstep mission reads back exactly, Foxglove's schema names read
back with the mcap reader, a writer killed with -9 leaves a readable log, signed MAVLink frames
are stored unsigned and valid, the fleet's frame tap feeds the log, bad files are refused."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import WallClock
from gcs.link.signing import SigningConfig, signing_timestamp
from gcs.observe.log import (
    LogFileError,
    MissionLog,
    read_log,
    strip_signature,
)
from gcs.records import RECORD_VERSION
from planners.errors import OutriderError
from planners.grid import Grid
from tests.support.link_sim import SimVehicle, fleet_for, poll, running_sim
from tests.support.mission_log import EPOCH_S, build_small, write_lockstep_log

REPO = Path(__file__).resolve().parents[3]
GRID = Grid(4, 6, 10.0, "EPSG:32632", 650_000.0, 5_480_000.0)
KEY = bytes(range(32))


def _small_log(path: Path, **kw: object) -> MissionLog:
    return MissionLog(
        path,
        mission_text="[test]\n",
        mission_source="missions/t.toml",
        grid=GRID,
        vehicles=[("ugv", "ugv"), ("uav1", "fixed_wing")],
        unix_epoch_s=EPOCH_S,
        **kw,  # type: ignore[arg-type]
    )


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    path = tmp_path_factory.mktemp("log") / "run" / "gcs.mcap"
    written = write_lockstep_log(path, max_time_s=60.0)
    return path, written


def test_a_lockstep_log_reads_back_exactly(lockstep: tuple[Path, object]) -> None:
    path, w = lockstep
    data = read_log(path)
    assert not data.truncated and data.problem is None
    assert data.steps == w.steps  # type: ignore[attr-defined]
    assert len(data.steps) == 121
    # the snapshots read back equal (float32), at their mission times
    assert [t for t, _ in data.snapshots] == [t for t, _ in w.layers]  # type: ignore[attr-defined]
    for (_, got), (_, want) in zip(data.snapshots, w.layers, strict=True):  # type: ignore[attr-defined]
        assert got.keys() == want.keys()
        for k in want:
            assert got[k].dtype == np.float32 and np.array_equal(got[k], want[k])
    ctl, _ = build_small(data.mission_text, data.mission_source)
    assert data.grid == ctl.grid
    assert data.vehicles == [("ugv", "ugv"), ("uav1", "fixed_wing"), ("uav2", "fixed_wing")]
    assert data.record_version == RECORD_VERSION and data.outrider_version
    assert data.metadata["test"] == "lockstep"
    assert data.attachments == ["test.toml"]
    assert len(data.fixes["ugv"]) == 121 and data.fixes["uav1"][0].heading_rad is not None
    first_in = data.steps[0][0]["telemetry"][0]
    lat, lon = ctl.grid.world_to_latlon(first_in["x_m"], first_in["y_m"])
    assert data.fixes["ugv"][0].lat_deg == pytest.approx(float(lat), abs=1e-12)
    assert data.fixes["ugv"][0].lon_deg == pytest.approx(float(lon), abs=1e-12)
    assert data.events == [{"now_s": 0.0, "kind": "mission_started", "data": {"uavs": 2}}]
    assert data.summary is not None and data.summary["estimated_exposure"] == 1.25
    route = data.geojson["/ugv/route"][0][1]
    assert route["features"][0]["geometry"]["type"] == "LineString"
    assert data.topics["/controller/input"].schema == "outrider.ControllerInput"
    assert data.topics["/belief/snapshot"].message_encoding == "npz"


def test_the_foxglove_schema_names_read_back_with_mcap(lockstep: tuple[Path, object]) -> None:
    path, w = lockstep
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    by_topic = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert by_topic["/vehicles/ugv/fix"] == "foxglove.LocationFix"
    assert by_topic["/vehicles/uav2/fix"] == "foxglove.LocationFix"
    assert by_topic["/ugv/route"] == "foxglove.GeoJSON"
    assert by_topic["/uav1/plan"] == "foxglove.GeoJSON"
    for layer in ("exposure", "entropy", "coverage"):
        assert by_topic[f"/belief/{layer}"] == "foxglove.Grid"
    assert by_topic["/controller/output"] == "outrider.ControllerOutput"
    assert summary.statistics is not None and summary.statistics.message_count > 500
    # a Grid is placed in frame "mission" with its rows running north (our row 0 is north)
    from mcap_protobuf.decoder import DecoderFactory

    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        _, channel, _msg, proto = next(reader.iter_decoded_messages(topics=["/belief/exposure"]))
    assert channel.message_encoding == "protobuf"
    assert proto.frame_id == "mission"
    assert [f.name for f in proto.fields] == ["value"]
    grid = np.frombuffer(proto.data, dtype="<f4").reshape(-1, proto.column_count)
    want = w.layers[0][1]["exposure"]  # type: ignore[attr-defined]
    assert np.array_equal(grid, want[::-1])


def test_layers_are_checked_and_a_closed_log_refuses_writes(tmp_path: Path) -> None:
    path = tmp_path / "gcs.mcap"
    mlog = _small_log(path)
    with pytest.raises(OutriderError, match="shape"):
        mlog.layers(0.0, {"exposure": np.zeros((3, 3))})
    with pytest.raises(OutriderError, match="layer name"):
        mlog.layers(0.0, {"bad name": np.zeros(GRID.shape)})
    mlog.layers(1.0, {"ownership": np.arange(24).reshape(GRID.shape)})
    mlog.close()
    mlog.close()  # idempotent
    with pytest.raises(LogFileError, match="closed"):
        mlog.event(2.0, "late", {})
    mlog.mavlink_frame(2.0, "udpin:0.0.0.0:14550", "rx", b"\xfe")  # dropped, no error
    data = read_log(path)
    assert np.array_equal(data.snapshots[0][1]["ownership"], np.arange(24).reshape(GRID.shape))
    with pytest.raises(LogFileError, match="already exists"):
        _small_log(path)


def test_a_layer_snapshot_is_compressed_while_the_steps_go_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The full-resolution snapshot of a whole-country world takes ~0.7 s to compress: it is
    made off the caller's thread, so steps logged meanwhile do not wait, and it reaches the
    file with its own mission time (written when ready, or at close)."""
    import threading

    import gcs.observe.log as log_mod

    release = threading.Event()
    real = np.savez_compressed

    def slow(*a: object, **kw: object) -> None:
        assert release.wait(30.0), "the test never released the compression"
        real(*a, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(log_mod.np, "savez_compressed", slow)
    path = tmp_path / "gcs.mcap"
    mlog = _small_log(path)
    layer = np.arange(24, dtype=float).reshape(GRID.shape)
    done = threading.Event()

    def steps() -> None:
        mlog.layers(1.0, {"reward": layer})
        for k in range(5):
            mlog.step({"now_s": 1.0 + 0.5 * k}, {"now_s": 1.0 + 0.5 * k})
        done.set()

    worker = threading.Thread(target=steps, daemon=True)
    worker.start()
    assert done.wait(20.0), "a step waited for the snapshot's compression"
    release.set()
    mlog.layers(4.0, {"reward": 2 * layer})  # waits for the first (written first)
    mlog.close()  # the second is written before the file ends
    data = read_log(path)
    assert [now for now, _ in data.snapshots] == [1.0, 4.0]
    assert np.array_equal(data.snapshots[0][1]["reward"], layer)
    assert np.array_equal(data.snapshots[1][1]["reward"], 2 * layer)
    assert len(data.steps) == 5


def test_layers_are_copied_and_their_grids_keep_the_files_log_times_in_order(
    tmp_path: Path,
) -> None:
    """A layer changed by the caller after ``layers()`` returns (the controller's next step)
    is logged as it was; its display Grid, made on the log's thread, carries the layers' time
    and is written at a log time no earlier than the records before it in the file."""
    from mcap_protobuf.decoder import DecoderFactory

    path = tmp_path / "gcs.mcap"
    mlog = _small_log(path)
    layer = np.arange(24, dtype=np.float32).reshape(GRID.shape)
    kept = layer.copy()
    mlog.step({"now_s": 2.5}, {"now_s": 2.5})
    mlog.layers(2.0, {"exposure": layer})  # a layer time before the last step logged
    layer += 100.0  # the caller goes on changing its own array
    owned = np.full(GRID.shape, 7.0, dtype=np.float32)
    mlog.layers(3.0, {"exposure": owned}, copy=False)  # handed over: not copied
    mlog.step({"now_s": 3.5}, {"now_s": 3.5})
    mlog.close()
    data = read_log(path)
    assert [now for now, _ in data.snapshots] == [2.0, 3.0]
    assert np.array_equal(data.snapshots[0][1]["exposure"], kept)
    assert np.array_equal(data.snapshots[1][1]["exposure"], owned)
    with path.open("rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times == sorted(times)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        grids = [
            (m.log_time, p)
            for _, _, m, p in reader.iter_decoded_messages(topics=["/belief/exposure"])
        ]
    epoch_ns = int(EPOCH_S * 1e9)
    stamps = [p.timestamp.seconds * 10**9 + p.timestamp.nanos - epoch_ns for _, p in grids]
    assert stamps == [2 * 10**9, 3 * 10**9]
    assert grids[0][0] - epoch_ns >= 2.5e9  # written after the step at 2.5 s
    first = np.frombuffer(grids[0][1].data, dtype="<f4").reshape(GRID.shape)
    assert np.array_equal(first, kept[::-1])


# ---- crash safety -----------------------------------------------------------------------------

_WRITER = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from gcs.clock import WallClock
    from gcs.observe.log import MissionLog
    from planners.grid import Grid

    grid = Grid(4, 6, 10.0, "EPSG:32632", 650000.0, 5480000.0)
    log = MissionLog(Path(sys.argv[1]), mission_text="[test]\\n", mission_source="t.toml",
                     grid=grid, vehicles=[("ugv", "ugv")], unix_epoch_s=1.75e9,
                     flush_period_s=0.2)
    clock = WallClock()
    i = 0
    while True:
        t = 0.5 * i
        tel = [{"vehicle": 0, "x_m": 650000.0 + i, "y_m": 5479980.0, "yaw_rad": 0.0,
                "alt_m": 0.0, "odometer_m": float(i), "active": True, "waypoint_index": None}]
        log.step({"now_s": t, "telemetry": tel, "observations": []},
                 {"now_s": t, "ugv": None, "uavs": [], "replanned": False, "new_threats": []})
        print(i, log.flush_count, flush=True)
        i += 1
        clock.sleep(0.005)
    """
)


def test_a_log_killed_with_sigkill_reads_back_to_its_last_flush(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    lines: list[tuple[int, int]] = []
    clock = None
    with subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    ) as proc:
        try:
            assert proc.stdout is not None
            for line in proc.stdout:
                i, flushes = (int(x) for x in line.split())
                lines.append((i, flushes))
                clock = clock or WallClock()
                if clock.now() > 1.2:
                    break
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
        err = proc.stderr.read() if proc.stderr else ""
    assert proc.returncode == -signal.SIGKILL, err
    assert lines[-1][1] >= 4  # flushed every 0.2 s of wall time (and once at the start)
    # step a is on disk if a flush started after it was written: one that completed after a
    # later line reported two more completed flushes than line a did
    last_count = lines[-1][1]
    guaranteed = max((i for i, c in lines if c + 2 <= last_count), default=-1) + 1
    data = read_log(path)
    assert data.truncated and data.problem is not None and data.summary is None
    assert len(data.steps) >= guaranteed > 0, (guaranteed, len(data.steps), data.problem)
    for k, (inp, out) in enumerate(data.steps):
        assert inp["now_s"] == out["now_s"] == 0.5 * k
        assert inp["telemetry"][0]["odometer_m"] == float(k)


def test_a_log_cut_anywhere_reads_back_a_prefix(
    lockstep: tuple[Path, object], tmp_path: Path
) -> None:
    path, w = lockstep
    raw = path.read_bytes()
    for frac in (0.3, 0.7, 0.97):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(raw[: int(len(raw) * frac)])
        data = read_log(cut)
        assert data.truncated
        assert data.steps == w.steps[: len(data.steps)]  # type: ignore[attr-defined]
    assert len(data.steps) > 0


def test_the_flush_thread_keeps_the_file_current(tmp_path: Path) -> None:
    path = tmp_path / "open.mcap"
    with _small_log(path, flush_period_s=0.05) as mlog:
        rec = {"now_s": 0.0, "telemetry": [], "observations": []}
        mlog.step(rec, {"now_s": 0.0, "ugv": None, "uavs": [], "replanned": False,
                        "new_threats": []})  # fmt: skip
        n = mlog.flush_count
        assert poll(lambda: mlog.flush_count >= n + 2, timeout_s=30.0)
        data = read_log(path)  # the writer is still open
        assert data.truncated and len(data.steps) == 1
        assert mlog.flush_wall_s / mlog.flush_count < 0.05


# ---- MAVLink frames -----------------------------------------------------------------------------


def _signed_sender(key: bytes) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 2
    mav.signing.timestamp = signing_timestamp(EPOCH_S)
    return mav


def _position() -> object:
    return mavlink.MAVLink_global_position_int_message(
        1234, 495_170_000, 112_790_000, 300_000, 12_000, 150, -20, 3, 9000
    )


def test_signed_frames_are_stored_as_valid_unsigned_frames(tmp_path: Path) -> None:
    signed = bytes(_position().pack(_signed_sender(KEY)))  # type: ignore[attr-defined]
    assert signed[2] & 0x01 and len(signed) > 13
    unsigned_mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    unsigned = bytes(_position().pack(unsigned_mav))  # type: ignore[attr-defined]
    v1 = bytes(mavlink1.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mavlink1.MAVLink(None)))
    path = tmp_path / "frames.mcap"
    with _small_log(path) as mlog:
        mlog.mavlink_frame(1.0, "tcp:127.0.0.1:5760", "rx", signed)
        mlog.mavlink_frame(1.5, "tcp:127.0.0.1:5760", "rx", unsigned)
        mlog.mavlink_frame(2.0, "udpin:0.0.0.0:14550", "tx", v1)
        # a signed frame of an unknown message id cannot be made valid: dropped and counted
        unknown = bytearray(signed)
        unknown[7:10] = b"\xff\xff\xff"
        mlog.mavlink_frame(2.5, "tcp:127.0.0.1:5760", "rx", bytes(unknown))
        assert mlog.frames_stored == 3 and mlog.frames_dropped == 1
    data = read_log(path)
    rx = data.frames["/mavlink/tcp:127.0.0.1:5760/rx"]
    assert [t for t, _ in rx] == [1.0, 1.5]
    stored = rx[0][1]
    assert len(stored) == len(signed) - 13 and not stored[2] & 0x01
    assert stored == unsigned  # same header and payload, the unsigned CRC
    parser = mavlink.MAVLink(None)  # no signing: a signed or bad-CRC frame would not pass
    msg = parser.decode(bytearray(stored))
    assert msg.get_type() == "GLOBAL_POSITION_INT" and msg.lat == 495_170_000
    assert msg.get_payload() == parser.decode(bytearray(signed)).get_payload()
    assert data.frames["/mavlink/udpin:0.0.0.0:14550/tx"] == [(2.0, v1)]
    assert strip_signature(v1) == v1 and strip_signature(unsigned) == unsigned
    assert data.topics["/mavlink/udpin:0.0.0.0:14550/tx"].schema == "mavlink.Frame"


def test_the_fleet_frame_tap_feeds_the_log_with_signatures_stripped(tmp_path: Path) -> None:
    path = tmp_path / "tap.mcap"
    seen: dict[str, set[int]] = {"rx": set(), "tx": set()}
    signed = {"rx": 0, "tx": 0}
    with _small_log(path) as mlog:

        def tap(link: str, direction: str, frame: bytes, now: float) -> None:
            seen[direction].add(frame[7] | frame[8] << 8 | frame[9] << 16)
            signed[direction] += bool(frame[2] & 0x01)
            mlog.mavlink_frame(now, link, direction, frame)

        hb, gpi = mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
        with (
            running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=10.0, signing_key=KEY) as sim,
            fleet_for(sim, signing=SigningConfig(KEY)) as fleet,
        ):
            fleet.set_frame_tap(tap)
            assert poll(lambda: {hb, gpi} <= seen["rx"] and hb in seen["tx"], timeout_s=10.0)
            fleet.set_frame_tap(None)
            endpoint = fleet.endpoints[0]
    assert signed["rx"] > 0 and signed["tx"] > 0  # the link signs both ways
    data = read_log(path)
    rx = data.frames[f"/mavlink/{endpoint}/rx"]
    tx = data.frames[f"/mavlink/{endpoint}/tx"]
    assert len(rx) >= 2 and len(tx) >= 1
    parser = mavlink.MAVLink(None)  # unsigned: every stored frame must parse with a good CRC
    types = set()
    for _, frame in rx + tx:
        assert not frame[2] & 0x01
        types.add(parser.decode(bytearray(frame)).get_type())
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT"} <= types


# ---- bad files ----------------------------------------------------------------------------------


def test_bad_files_get_a_clear_error_naming_them(tmp_path: Path) -> None:
    missing = tmp_path / "missing.mcap"
    with pytest.raises(LogFileError, match=r"missing\.mcap: no such file"):
        read_log(missing)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogFileError, match=r"empty\.mcap: empty file"):
        read_log(empty)
    toml = tmp_path / "mission.toml"
    toml.write_text("[world]\nseed = 0\n")
    with pytest.raises(LogFileError, match=r"mission\.toml: not an MCAP file"):
        read_log(toml)
    magic_only = tmp_path / "magic.mcap"
    magic_only.write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(LogFileError, match=r"magic\.mcap: corrupt MCAP header"):
        read_log(magic_only)
    bad_header = tmp_path / "bad.mcap"
    bad_header.write_bytes(b"\x89MCAP0\r\n" + b"\x05" + struct.pack("<Q", 2) + b"xx" * 40)
    with pytest.raises(LogFileError, match=r"bad\.mcap: corrupt MCAP header"):
        read_log(bad_header)
    with pytest.raises(LogFileError, match="is a folder"):
        read_log(tmp_path)
    assert issubclass(LogFileError, OutriderError)


def test_an_mcap_that_is_not_a_mission_log_is_refused(tmp_path: Path) -> None:
    import foxglove

    path = tmp_path / "other.mcap"
    ctx = foxglove.Context()
    with foxglove.open_mcap(path, context=ctx):
        foxglove.Channel("/x", context=ctx).log(json.dumps({"a": 1}).encode())
    with pytest.raises(LogFileError, match="not an Outrider mission log"):
        read_log(path)


def test_big_layers_are_shown_in_blocks_that_keep_north_up() -> None:
    from gcs.observe.log import display_grid

    a = np.zeros((600, 500), dtype=np.float32)
    a[0:3, 0:3] = 9.0  # the north-west block
    out, k = display_grid(a)
    assert k == 3 and out.shape == (200, 167)
    assert out[0, 0] == 9.0 and out[1:, :].max() == 0.0
    own = np.arange(600 * 500, dtype=np.float32).reshape(600, 500)
    cat, k = display_grid(own, categorical=True)
    assert cat[1, 1] == own[3, 3]  # a block's value is one of its cells, never a mean
    # a block's mean is of its cells that are not NaN (NaN if none); the edge blocks are cut
    rng = np.random.default_rng(4)
    b = rng.random((601, 517)).astype(np.float32)
    b[rng.random(b.shape) < 0.2] = np.nan
    b[:4, :4] = np.nan
    out, k = display_grid(b)
    assert k == 3 and out.shape == (201, 173) and np.isnan(out[0, 0])
    for i, j in ((1, 1), (200, 172), (37, 100)):
        block = b[3 * i : 3 * i + 3, 3 * j : 3 * j + 3]
        assert out[i, j] == pytest.approx(float(np.nanmean(block.astype(np.float64))), rel=1e-6)
