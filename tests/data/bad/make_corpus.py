"""Regenerate the machine-made files of the bad-input corpus (tests/data/bad, README.md there).

    .venv/bin/python tests/data/bad/make_corpus.py            # everything
    .venv/bin/python tests/data/bad/make_corpus.py --no-mcap  # all but the mission logs

The hand-written files (most .toml, .osm, .plan and .key files) are not touched. The files
made here are binary or too regular to write by hand: random bytes come from a seeded
generator and gzip streams carry no time stamp, so they come out the same each run. The
mission logs (``mcap/``) come from a real, short ``outrider demo`` run on a 1 km world (about
15 s; the simulator on loopback TCP), so their bytes differ from run to run while what is
wrong with each stays the same.

``osm/truncated.osm.pbf`` is the first 4 KiB of ``liechtenstein-2021-10-28.osm.pbf`` from
``$OUTRIDER_OSM_DIR`` (default ``../shared/osm`` beside the checkout): OpenStreetMap data,
(c) OpenStreetMap contributors, ODbL 1.0.
"""

from __future__ import annotations

import argparse
import bz2
import gzip
import json
import os
import random
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
SEED = 20240515
PBF_HEAD_BYTES = 4096

# the mission the logs are made from: the smallest procedural world, one UGV, one UAV
LOG_MISSION = """\
# the source mission of tests/data/bad/mcap (make_corpus.py): a 1 km world, 1 UGV + 1 UAV
version = 2

[world]
seed = 0
size_m = 1000.0

[[vehicles]]
name = "ugv"
type = "ugv"
sysid = 1
endpoint = "tcp:127.0.0.1:5760"

[[vehicles]]
name = "uav1"
type = "fixed_wing"
sysid = 2
endpoint = "tcp:127.0.0.1:5770"
"""
LOG_MAX_TIME_S = 8


def write(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    print(f"{path.relative_to(HERE)}  {len(data)} bytes")


def text_files(rng: random.Random) -> None:
    mission = HERE / "mission"
    # Latin-1 text where UTF-8 belongs ("Zürich" as one byte 0xfc)
    write(
        mission / "not_utf8.toml",
        "# bad mission: Latin-1 bytes, not UTF-8\nversion = 2\n\n[[vehicles]]\n"
        'name = "Z\u00fcrich"\ntype = "ugv"\n'.encode("latin-1"),
    )
    depth = 2000  # beyond Python's recursion limit in tomllib's (and json's) recursive parser
    nest = b"[" * depth + b"]" * depth
    write(
        mission / "deeply_nested.toml",
        b"# bad mission: an array nested 2000 deep\nx_deep = " + nest + b"\n",
    )
    write(
        mission / "huge_integer.toml",
        b"# bad mission: an integer of 5000 digits (Python refuses to read more than 4300)\n"
        b"version = 2\n\n[world]\nseed = " + b"9" * 5000 + b"\n",
    )
    write(HERE / "keys" / "not_utf8.key", b"# bad key: not UTF-8\n\xff\xfe" + b"\x00k" * 32 + b"\n")
    plan = HERE / "plan"
    write(plan / "not_utf8.plan", b'{"fileType": "Plan", "groundStation": "Outr\xefder"}\n')
    write(plan / "deeply_nested.plan", b'{"fileType": "Plan", "x": ' + nest + b"}\n")
    write(
        plan / "huge_integer.plan",
        b'{"fileType": "Plan", "version": ' + b"1" * 5000 + b"}\n",
    )


def osm_files(rng: random.Random) -> None:
    osm = HERE / "osm"
    src_dir = Path(os.environ.get("OUTRIDER_OSM_DIR", ROOT.parent / "shared" / "osm"))
    src = src_dir / "liechtenstein-2021-10-28.osm.pbf"
    with src.open("rb") as f:
        write(osm / "truncated.osm.pbf", f.read(PBF_HEAD_BYTES))
    # a valid gzip stream whose content is random bytes
    write(osm / "garbage_inside.osm.gz", gzip.compress(rng.randbytes(2048), mtime=0))
    # the gzip magic and header, then random bytes: a broken deflate stream
    write(osm / "broken.osm.gz", b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\x03" + rng.randbytes(512))
    # a valid .osm.gz cut in half: the stream ends before its end
    small = gzip.compress((osm / "small.osm").read_bytes(), mtime=0)
    write(osm / "truncated.osm.gz", small[: len(small) // 2])
    # the bzip2 magic, then random bytes
    write(osm / "broken.osm.bz2", b"BZh9" + rng.randbytes(512))
    # a valid .osm.bz2 of something that is not OSM
    write(osm / "garbage_inside.osm.bz2", bz2.compress(b"just some text, not OpenStreetMap\n" * 20))
    # random bytes named like a PBF
    write(osm / "random.osm.pbf", rng.randbytes(4096))


# ---- mission logs ---------------------------------------------------------------------------


def demo_log(tmp: Path) -> bytes:
    mission = tmp / "mission.toml"
    mission.write_text(LOG_MISSION, encoding="utf-8")
    out = tmp / "run"
    cmd = [
        sys.executable, "-m", "gcs.cli", "demo", "--mission", str(mission), "--out", str(out),
        "--no-rrd", "--quiet", "--speedup", "10", "--max-time", str(LOG_MAX_TIME_S),
    ]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    if proc.returncode not in (0, 3):  # 3: aborted at --max-time, as asked
        sys.exit(f"outrider demo failed ({proc.returncode}):\n{proc.stderr}")
    return (out / "gcs.mcap").read_bytes()


def chunk_offsets(data: bytes) -> list[tuple[int, int]]:
    """(offset, record length) of each chunk record, in file order."""
    import io

    from mcap.reader import make_reader

    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    return [(ci.chunk_start_offset, ci.chunk_length) for ci in summary.chunk_indexes]


def corrupt_chunk(data: bytes, offset: int, *, crc_only: bool) -> bytes:
    """``data`` with the chunk record at ``offset`` damaged: its stored CRC of the uncompressed
    records (``crc_only``), or 16 bytes of its compressed records."""
    out = bytearray(data)
    # opcode (1), record length (8), start time (8), end time (8), uncompressed size (8)
    crc_at = offset + 1 + 8 + 8 + 8 + 8
    if crc_only:
        out[crc_at : crc_at + 4] = struct.pack("<I", struct.unpack_from("<I", data, crc_at)[0] ^ 1)
        return bytes(out)
    (name_len,) = struct.unpack_from("<I", data, crc_at + 4)
    records_at = crc_at + 4 + 4 + name_len + 8  # compression name, then records' length
    for k in range(64, 80):
        out[records_at + k] ^= 0xFF
    return bytes(out)


def rewrite(
    data: bytes,
    *,
    meta: dict[str, str] | None = None,
    spoil_topic: str | None = None,
    max_steps: int = 4,
) -> bytes:
    """A shortened copy of a log, written with the ``mcap`` package: the header, schemas,
    channels, metadata and attachments, the messages of the first ``max_steps`` controller
    steps but no raw MAVLink frames or belief layers; ``meta`` replaces keys of the mission
    metadata, ``spoil_topic`` names a topic whose first message is replaced by bytes that are
    no JSON."""
    import io

    from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import Writer

    out = io.BytesIO()
    w = Writer(out)
    schemas: dict[int, int] = {}
    channels: dict[int, tuple[int, str]] = {}
    kept: dict[str, int] = {}
    spoiled = False
    for rec in StreamReader(io.BytesIO(data), validate_crcs=True).records:
        if isinstance(rec, Header):
            w.start(profile=rec.profile, library=rec.library)
        elif isinstance(rec, Schema):
            schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            sid = schemas.get(rec.schema_id, 0)
            cid = w.register_channel(rec.topic, rec.message_encoding, sid, dict(rec.metadata))
            channels[rec.id] = (cid, rec.topic)
        elif isinstance(rec, Message):
            cid, topic = channels[rec.channel_id]
            if topic.startswith(("/mavlink/", "/belief/")):
                continue
            n = kept.get(topic, 0)
            if topic in ("/controller/input", "/controller/output") and n >= max_steps:
                continue
            if n >= 2 * max_steps:
                continue
            kept[topic] = n + 1
            payload = rec.data
            if topic == spoil_topic and not spoiled:
                payload, spoiled = b'{"now_s": 0.0, "telemetry": [', True
            w.add_message(cid, rec.log_time, payload, rec.publish_time, rec.sequence)
        elif isinstance(rec, Metadata):
            values = dict(rec.metadata)
            if rec.name == "outrider.mission" and meta:
                values.update(meta)
            w.add_metadata(rec.name, values)
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
    w.finish()
    return out.getvalue()


def foreign_log() -> bytes:
    """A valid MCAP file from another tool: a JSON topic of its own, no Outrider metadata."""
    import io

    from mcap.writer import Writer

    out = io.BytesIO()
    w = Writer(out)
    w.start(profile="", library="another-tool/1.0")
    schema = w.register_schema(
        "weather.Reading",
        "jsonschema",
        json.dumps({"type": "object", "properties": {"temp_c": {"type": "number"}}}).encode(),
    )
    ch = w.register_channel("/weather/reading", "json", schema)
    for i in range(5):
        t = 1_700_000_000_000_000_000 + i * 1_000_000_000
        w.add_message(ch, t, json.dumps({"temp_c": 20.0 + i}).encode(), t)
    w.add_metadata("weather.station", {"name": "roof"})
    w.finish()
    return out.getvalue()


def mcap_files(rng: random.Random) -> None:
    mcap = HERE / "mcap"
    write(mcap / "empty.mcap", b"")
    write(mcap / "random.mcap", rng.randbytes(4096))
    write(mcap / "foreign.mcap", foreign_log())
    with tempfile.TemporaryDirectory(prefix="outrider-corpus-") as tmp:
        log = demo_log(Path(tmp))
    chunks = chunk_offsets(log)
    if len(chunks) < 3:
        sys.exit(f"the demo log has {len(chunks)} chunks; the corpus needs 3 or more")
    middle = chunks[len(chunks) // 2][0]
    write(mcap / "header_cut.mcap", log[:20])
    # cut inside the middle chunk: what a crash leaves (the writer never finished the file)
    write(mcap / "truncated.mcap", log[: middle + chunks[len(chunks) // 2][1] // 2])
    write(mcap / "corrupt_chunk_crc.mcap", corrupt_chunk(log, middle, crc_only=True))
    write(mcap / "corrupt_chunk_data.mcap", corrupt_chunk(log, middle, crc_only=False))
    write(mcap / "log_version_2.mcap", rewrite(log, meta={"log_version": "2"}))
    write(mcap / "record_version_99.mcap", rewrite(log, meta={"record_version": "99"}))
    write(mcap / "bad_metadata.mcap", rewrite(log, meta={"grid": "{not json"}))
    write(mcap / "bad_message.mcap", rewrite(log, spoil_topic="/controller/input"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--no-mcap", action="store_true", help="leave the mission logs alone")
    a = p.parse_args(argv)
    rng = random.Random(SEED)
    text_files(rng)
    osm_files(rng)
    if not a.no_mcap:
        mcap_files(rng)
    return 0


if __name__ == "__main__":
    sys.exit(main())
