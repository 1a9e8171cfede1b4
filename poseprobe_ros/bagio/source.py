"""Raw messages of an MCAP file or rosbag2 directory, surviving truncation and corrupt chunks.

Convention: times are integer nanoseconds (`log_time_ns`); messages come back in
log-time order (stable for equal times). Damage never passes silently: whatever
could not be read is described in `RawBag.notes`.
"""
from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import lz4.frame
import yaml
import zstandard
from mcap_ros2._dynamic import generate_dynamic

from poseprobe_ros.core.errors import BagError

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class BagMessage:
    """One serialised message: CDR `data` as recorded, ready to replay."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class DecodedMessage:
    """One decoded message (an mcap_ros2 object with the ROS field names)."""

    topic: str
    msgtype: str
    log_time_ns: int
    message: Any


@dataclass
class RawBag:
    """All readable messages of a bag, with their schemas, and what could not be read."""

    messages: list[BagMessage] = field(default_factory=list)
    schema_text: dict[str, str] = field(default_factory=dict)  # msgtype -> concatenated .msg text
    topic_types: dict[str, str] = field(default_factory=dict)  # topic -> msgtype
    notes: list[str] = field(default_factory=list)
    damage: list[str] = field(default_factory=list)  # the subset of notes about truncation / corruption
    truncated: bool = False
    unknown_channel_counts: dict[tuple[str, int], int] = field(default_factory=dict, repr=False)  # (file, id) -> n

    def add_damage(self, note: str) -> None:
        """Record that part of the file could not be read."""
        self.truncated = True
        self.damage.append(note)
        self.notes.append(note)


def bag_files(path: str | os.PathLike) -> list[Path]:
    """The .mcap files of a bag: the file itself, or a rosbag2 directory's files in metadata order."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory (expected an .mcap file or a rosbag2 directory)")
    if path.is_file():
        return [path]
    listed: list[Path] = []
    meta = path / "metadata.yaml"
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8")) or {}
        except yaml.YAMLError as exc:
            raise BagError(f"{meta}: not valid YAML ({str(exc).splitlines()[0]})") from None
        info = info.get("rosbag2_bagfile_information", {}) if isinstance(info, dict) else {}
        storage = info.get("storage_identifier", "mcap")
        if storage != "mcap":
            raise BagError(f"{meta}: storage_identifier is {storage!r}, expected 'mcap'")
        for rel in info.get("relative_file_paths") or []:
            candidate = path / rel
            if not candidate.is_file():
                raise BagError(f"{meta}: lists {rel}, which is missing from {path}")
            listed.append(candidate)
    if not listed:
        listed = sorted(path.glob("*.mcap"))
    if not listed:
        raise BagError(f"{path}: directory holds no .mcap file (expected a rosbag2 directory with metadata.yaml)")
    return listed


# MCAP record opcodes this reader uses (MCAP specification, "Records").
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_FOOTER = 0x03, 0x04, 0x05, 0x06, 0x02


class _Truncated(Exception):
    """A record ended before its declared length."""


class _Cursor:
    """Little-endian field reader over one record body (raises _Truncated past the end)."""

    def __init__(self, body: memoryview) -> None:
        self.body, self.pos = body, 0

    def take(self, n: int) -> memoryview:
        if self.pos + n > len(self.body):
            raise _Truncated
        out = self.body[self.pos : self.pos + n]
        self.pos += n
        return out

    def unpack(self, fmt: str) -> tuple:
        return struct.unpack(fmt, self.take(struct.calcsize(fmt)))

    def string(self) -> str:
        (n,) = self.unpack("<I")
        return bytes(self.take(n)).decode("utf-8")

    def rest(self) -> memoryview:
        out = self.body[self.pos :]
        self.pos = len(self.body)
        return out


def _records(buf: memoryview, pos: int) -> Iterator[tuple[int, memoryview, bool, int]]:
    """(opcode, body, complete, offset) of each record from `pos`; the last may be incomplete."""
    while pos < len(buf):
        if pos + 9 > len(buf):
            yield 0, buf[pos:pos], False, pos
            return
        opcode = buf[pos]
        (length,) = struct.unpack("<Q", buf[pos + 1 : pos + 9])
        body = buf[pos + 9 : pos + 9 + length]
        complete = pos + 9 + length <= len(buf)
        yield opcode, body, complete, pos
        if not complete or opcode == _OP_FOOTER:
            return
        pos += 9 + length


def _decompress(compression: str, data: bytes, size: int, complete: bool) -> bytes:
    """Chunk records; from a truncated chunk, as much as the compressed prefix yields."""
    if compression == "":
        return data
    if compression == "zstd":
        if complete:
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        return zstandard.ZstdDecompressor().decompressobj().decompress(data)
    if compression == "lz4":
        if complete:
            return lz4.frame.decompress(data)
        return lz4.frame.LZ4FrameDecompressor().decompress(data)
    raise ValueError(f"unsupported chunk compression {compression!r} (expected zstd, lz4 or none)")


def _read_one_file(path: Path, bag: RawBag) -> None:
    buf = memoryview(path.read_bytes())
    if bytes(buf[: len(MCAP_MAGIC)]) != MCAP_MAGIC:
        raise BagError(f"{path}: not an MCAP file (bad magic bytes; expected an .mcap written by rosbag2)")
    schemas: dict[int, tuple[str, str]] = {}  # id -> (name, encoding)
    schema_data: dict[int, bytes] = {}
    channels: dict[int, tuple[str, int, str]] = {}  # id -> (topic, schema id, message encoding)
    saw_footer = False
    first = len(bag.messages)
    for opcode, body, complete, offset in _records(buf, len(MCAP_MAGIC)):
        if opcode == _OP_FOOTER:
            saw_footer = complete
            break
        if opcode == _OP_CHUNK:
            inner = _open_chunk(path, body, complete, offset, bag)
            if inner is None:
                continue
            for op, rec, rec_complete, _ in _records(memoryview(inner), 0):
                if not rec_complete:
                    break
                _handle(path, op, rec, schemas, schema_data, channels, bag)
            if not complete:
                break
        elif complete:
            _handle(path, opcode, body, schemas, schema_data, channels, bag)
        else:
            break
    if not saw_footer:
        read = bag.messages[first:]
        last = f", the last at log time {max(m.log_time_ns for m in read)} ns" if read else ""
        bag.add_damage(
            f"{path.name}: truncated ({len(buf)} bytes, no MCAP footer): {len(read)} messages recovered{last}; "
            "whatever followed is lost"
        )
    for (name, cid), count in bag.unknown_channel_counts.items():
        if name == path.name:
            bag.notes.append(f"{name}: {count} messages on unknown channel {cid} skipped (its Channel record is lost)")


def _open_chunk(path: Path, body: memoryview, complete: bool, offset: int, bag: RawBag) -> bytes | None:
    """Decompressed records of a chunk (partial if truncated); None with a note if it is corrupt."""
    cur = _Cursor(body)
    try:
        start_ns, end_ns, size, crc = cur.unpack("<QQQI")
        compression = cur.string()
        (n,) = cur.unpack("<Q")
        data = bytes(cur.body[cur.pos : cur.pos + n])
        complete = complete and len(data) == n
        inner = _decompress(compression, data, size, complete)
    except (_Truncated, UnicodeDecodeError):
        return None  # the chunk header itself is cut off: the missing footer reports it
    except (ValueError, RuntimeError, zstandard.ZstdError) as exc:
        bag.add_damage(f"{path.name}: corrupt chunk at byte {offset} skipped ({exc}); its messages are lost")
        return None
    if complete and crc != 0 and zlib.crc32(inner) != crc:
        bag.add_damage(
            f"{path.name}: chunk at byte {offset} (log times {start_ns}..{end_ns} ns) fails its CRC; its messages are lost"
        )
        return None
    return inner


def _handle(path: Path, opcode: int, body: memoryview, schemas: dict, schema_data: dict, channels: dict, bag: RawBag) -> None:
    cur = _Cursor(body)
    try:
        if opcode == _OP_SCHEMA:
            (sid,) = cur.unpack("<H")
            name, encoding = cur.string(), cur.string()
            (n,) = cur.unpack("<I")
            schemas[sid] = (name, encoding)
            schema_data[sid] = bytes(cur.take(n))
        elif opcode == _OP_CHANNEL:
            cid, sid = cur.unpack("<HH")
            topic, message_encoding = cur.string(), cur.string()
            channels[cid] = (topic, sid, message_encoding)
        elif opcode == _OP_MESSAGE:
            cid, _sequence, log_time, _publish_time = cur.unpack("<HIQQ")
            _add_message(path, cid, log_time, bytes(cur.rest()), schemas, schema_data, channels, bag)
    except (_Truncated, UnicodeDecodeError):
        bag.add_damage(f"{path.name}: malformed record (opcode {opcode}) skipped")


def _add_message(
    path: Path, cid: int, log_time: int, data: bytes, schemas: dict, schema_data: dict, channels: dict, bag: RawBag
) -> None:
    channel = channels.get(cid)
    if channel is None:
        key = (path.name, cid)
        bag.unknown_channel_counts[key] = bag.unknown_channel_counts.get(key, 0) + 1
        return
    topic, sid, message_encoding = channel
    name, encoding = schemas.get(sid, ("", ""))
    if message_encoding != "cdr" or encoding != "ros2msg":
        note = f"{path.name}: topic {topic} is {encoding or 'schemaless'}/{message_encoding}, not ros2msg/cdr (skipped)"
        if note not in bag.notes:
            bag.notes.append(note)
        return
    bag.schema_text.setdefault(name, schema_data[sid].decode("utf-8", errors="replace"))
    bag.topic_types.setdefault(topic, name)
    bag.messages.append(BagMessage(topic, name, int(log_time), data))


def read_raw_bag(path: str | os.PathLike) -> RawBag:
    """Every readable message of a bag (file or rosbag2 directory) in log-time order, plus damage notes."""
    bag = RawBag()
    for file in bag_files(path):
        _read_one_file(file, bag)
    bag.messages.sort(key=lambda m: m.log_time_ns)
    return bag


def iter_bag_messages(path: str | os.PathLike) -> Iterator[BagMessage]:
    """Raw CDR messages of a bag in log-time order (for replaying into a ROS node)."""
    yield from read_raw_bag(path).messages


def message_decoder(bag: RawBag) -> Callable[[BagMessage], Any]:
    """A function decoding any message of `bag` with the bag's own schemas."""
    cache: dict[str, Callable[[bytes], Any]] = {}

    def decode(msg: BagMessage) -> Any:
        fn = cache.get(msg.msgtype)
        if fn is None:
            fn = cache[msg.msgtype] = generate_dynamic(msg.msgtype, bag.schema_text[msg.msgtype])[msg.msgtype]
        return fn(msg.data)

    return decode


def iter_decoded_messages(path: str | os.PathLike, topics: set[str] | None = None) -> Iterator[DecodedMessage]:
    """Decoded messages of a bag in log-time order, optionally only those on `topics`."""
    bag = read_raw_bag(path)
    decode = message_decoder(bag)
    for msg in bag.messages:
        if topics is None or msg.topic in topics:
            yield DecodedMessage(msg.topic, msg.msgtype, msg.log_time_ns, decode(msg))
