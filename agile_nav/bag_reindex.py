"""`reindex BAG`: make whole a bag whose recorder was killed, as `ros2 bag reindex` does.

A recorder killed with SIGKILL (or by a crash, or a harness that lost patience) leaves no
metadata.yaml, and an MCAP file without summary and footer, which neither rosbags nor an MCAP reader
opens, although every closed chunk is complete in it. `reindex` reads the file record by record (MCAP
records are length-prefixed: opcode u8, length u64) up to the first one the kill cut short, and writes
every message found through `agile_nav.bagio.BagWriter` into a bag like the one a clean close gives:
an indexed MCAP with summary and footer and a metadata.yaml with per-topic counts and time range.
A sqlite3 bag is read from its committed rows (the kill's open transaction is rolled back by sqlite)
and rewritten the same way. The bag's directory keeps its name and its storage file's name; the new
file replaces the old one only once it is complete, so an interrupted reindex can be run again.

    ros2 run agile_nav reindex BAG [BAG ...]
"""
from __future__ import annotations

import argparse
import os
import shutil
import sqlite3
import struct
import sys
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Iterator

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, McapRecord, Message, Schema
from mcap.stream_reader import breakup_chunk
from rosbags.rosbag2.metadata import parse_qos

from agile_nav.bagio import BagWriter

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length of the record's body


class ReindexError(RuntimeError):
    pass


@dataclass(frozen=True)
class ReindexResult:
    path: Path
    storage: str
    counts: dict[str, int]  # topic -> messages now in the bag
    dropped_bytes: int = 0  # the unreadable tail of the file: the open chunk the kill cut short
    skipped: int = 0  # messages of a channel whose definition was lost (none in our recorder's bags)
    notes: list[str] = field(default_factory=list)

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        topics = ", ".join(f"{t}: {n}" for t, n in sorted(self.counts.items())) or "no topics"
        lost = f"; {self.dropped_bytes} bytes of an unfinished record dropped" if self.dropped_bytes else ""
        skipped = f"; {self.skipped} messages of unknown channels skipped" if self.skipped else ""
        return f"{self.messages} messages ({topics}){lost}{skipped}"


class McapScan:
    """The schema, channel and message records of an MCAP file in file order, chunks opened, up to the
    data end or the first record that is cut short or damaged. After iterating: `complete` (the data
    section's end was reached), `dropped_bytes` (what could not be read) and `problem` (why)."""

    def __init__(self, path: Path):
        self.path = path
        self.size = path.stat().st_size
        self.end = 0  # offset after the last record read whole
        self.complete = False
        self.problem = ""

    @property
    def dropped_bytes(self) -> int:
        return 0 if self.complete else self.size - self.end

    def __iter__(self) -> Iterator[McapRecord]:
        with self.path.open("rb") as f:
            magic = f.read(len(MCAP_MAGIC))
            if magic != MCAP_MAGIC[:len(magic)]:
                raise ReindexError(f"{self.path} is not an MCAP file (it starts {magic!r})")
            self.end = len(magic)
            while True:
                head = f.read(_RECORD_HEAD.size)
                if len(head) < _RECORD_HEAD.size:
                    self.problem = "the file ends inside a record" if head else "the file ends"
                    return
                op, length = _RECORD_HEAD.unpack(head)
                # A length past the end of the file is a record the kill cut short.
                body = f.read(length) if length <= self.size - self.end - len(head) else b""
                if len(body) < length:
                    self.problem = f"record {op:#04x} at offset {self.end} is cut short"
                    return
                try:
                    records = _parse(op, body)
                except Exception as e:  # a damaged record: what precedes it is still good
                    self.problem = f"record {op:#04x} at offset {self.end} is damaged: {e}"
                    return
                self.end += len(head) + length
                if op == Opcode.DATA_END:
                    self.complete = True
                    return
                yield from records


def _parse(op: int, body: bytes) -> list[McapRecord]:
    stream = ReadDataStream(BytesIO(body))
    if op == Opcode.CHUNK:
        return breakup_chunk(Chunk.read(stream), validate_crc=True)
    if op == Opcode.SCHEMA:
        return [Schema.read(stream)]
    if op == Opcode.CHANNEL:
        return [Channel.read(stream)]
    if op == Opcode.MESSAGE:
        return [Message.read(stream, len(body))]
    return []  # indexes, attachments, metadata: rebuilt or not needed for the messages


def _copy_mcap(src: Path, out: BagWriter) -> tuple[int, int, list[str]]:
    """Every message of `src` into `out`; returns (dropped bytes, skipped messages, notes)."""
    scan = McapScan(src)
    schemas: dict[int, Schema] = {}
    topics: dict[int, str] = {}  # channel id -> topic, for the channels added to `out`
    skipped = 0
    notes: list[str] = []
    for rec in scan:
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel) and rec.id not in topics:
            schema = schemas.get(rec.schema_id)
            if schema is None:
                notes.append(f"channel {rec.topic} has no schema; its messages are skipped")
                continue
            qos = parse_qos(rec.metadata.get("offered_qos_profiles", ""))
            out.add_topic(rec.topic, schema.name, qos, msgdef=schema.data.decode())
            topics[rec.id] = rec.topic
        elif isinstance(rec, Message):
            topic = topics.get(rec.channel_id)
            if topic is None:
                skipped += 1
                continue
            out.write(topic, rec.log_time, rec.data)
    if not scan.complete:
        notes.append(f"{src.name} was not closed by its writer; read up to offset {scan.end} "
                     f"of {scan.size}: {scan.problem}")
    return scan.dropped_bytes, skipped, notes


def _copy_sqlite3(src: Path, out: BagWriter) -> tuple[int, int, list[str]]:
    """Every committed message of `src` into `out`. Opening it read-write lets sqlite roll back the
    transaction a kill left open (its hot journal), which is what makes the file consistent."""
    con = sqlite3.connect(src)
    try:
        try:
            defs = {t: text for t, text in con.execute(
                "SELECT topic_type, encoded_message_definition FROM message_definitions")}
        except sqlite3.OperationalError:  # an older schema: the type store has the definitions
            defs = {}
        names: dict[int, str] = {}
        for tid, name, msgtype, qos in con.execute(
                "SELECT id, name, type, offered_qos_profiles FROM topics ORDER BY id"):
            out.add_topic(name, msgtype, parse_qos(qos or ""), msgdef=defs.get(msgtype) or None)
            names[tid] = name
        skipped = 0
        for tid, t_ns, data in con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id"):
            if tid in names:
                out.write(names[tid], t_ns, data)
            else:
                skipped += 1
    except sqlite3.DatabaseError as e:
        raise ReindexError(f"{src} is not a readable sqlite3 bag: {e}") from e
    finally:
        con.close()
    return 0, skipped, []


def reindex(path: str | Path, ros_distro: str = "jazzy") -> ReindexResult:
    """Rebuild the bag directory `path` (one .mcap or .db3 file, with or without metadata.yaml) so that
    rosbags, `ros2 bag` and MCAP readers open it; returns what is in it. Raises ReindexError."""
    bag = Path(path)
    if not bag.is_dir():
        raise ReindexError(f"{bag} is not a bag directory")
    files = sorted(bag.glob("*.mcap")) + sorted(bag.glob("*.db3"))
    if len(files) != 1:
        raise ReindexError(f"{bag} holds {len(files)} storage files (.mcap or .db3); "
                           "reindex rebuilds a bag of exactly one")
    src = files[0]
    storage = "mcap" if src.suffix == ".mcap" else "sqlite3"
    work = bag / ".reindex"  # the new bag, until it is complete; named so that its file is src.name
    out = BagWriter(work / src.stem, storage, overwrite=True)
    try:
        dropped, skipped, notes = (_copy_mcap if storage == "mcap" else _copy_sqlite3)(src, out)
        out.close(ros_distro)
    except BaseException:
        out.abort()
        shutil.rmtree(work, ignore_errors=True)
        raise
    for suffix in ("-journal", "-wal", "-shm"):  # sqlite side files of the old file, rolled back
        src.with_name(src.name + suffix).unlink(missing_ok=True)
    os.replace(out.path / src.name, src)
    os.replace(out.path / "metadata.yaml", bag / "metadata.yaml")
    shutil.rmtree(work)
    return ReindexResult(bag, storage, dict(out.counts), dropped, skipped, notes)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="reindex", description=__doc__.split("\n\n")[0])
    p.add_argument("bags", nargs="+", type=Path, metavar="BAG", help="bag directory")
    p.add_argument("--ros-distro", default="jazzy", help="ros_distro the metadata states")
    a = p.parse_args(argv)
    rc = 0
    for bag in a.bags:
        try:
            r = reindex(bag, a.ros_distro)
        except Exception as e:  # one bag's problem, said in a line; the next bag is still tried
            print(f"reindex: {bag}: {e if isinstance(e, ReindexError) else f'{type(e).__name__}: {e}'}",
                  file=sys.stderr)
            rc = 1
            continue
        for note in r.notes:
            print(f"reindex: {bag}: {note}", file=sys.stderr)
        print(f"reindex: {bag} ({r.storage}): {r.summary()}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
