"""Raw messages of an MCAP file or rosbag2 directory, surviving truncation, garbage and corrupt chunks.

Convention: times are integer nanoseconds (`log_time_ns`); messages come back in
log-time order (stable for equal times). Damage never passes silently: a bad chunk
costs that chunk (or what follows the damage in it), the reader resynchronises on
the next valid chunk, and `RawBag.damage_report()` says what was lost per topic,
against the bag's own statistics where they survive.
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
class BagDamage:
    """What a damaged bag lost: messages per topic (read vs. the bag's statistics), chunks and bytes unreadable."""

    read: dict[str, int] = field(default_factory=dict)  # topic -> messages read
    expected: dict[str, int] = field(default_factory=dict)  # topic -> messages the bag holds (statistics)
    expected_known: bool = True  # False: a damaged file has no statistics (cut before its summary)
    chunks_total: int = 0
    chunks_total_known: bool = True
    chunks_unreadable: int = 0
    chunks_partial: int = 0  # cut, or corrupt after a readable prefix
    bytes_unreadable: int = 0  # skipped garbage and chunks lost whole
    bytes_missing: int = 0  # the part of a cut chunk past the end of the file (what followed it is unknown)
    notes: list[str] = field(default_factory=list)

    def lost(self, topic: str) -> int | None:
        """Messages of `topic` the damage cost; None when the bag's statistics are lost."""
        if not self.expected_known:
            return None
        return max(0, self.expected.get(topic, 0) - self.read.get(topic, 0))

    def expected_count(self, topic: str) -> int | None:
        """Messages the bag held on `topic`; None when unknown."""
        return self.expected.get(topic, 0) if self.expected_known else None

    def to_dict(self) -> dict:
        """The `bag_damage` section of metrics.json."""
        topics = sorted(set(self.read) | set(self.expected if self.expected_known else {}))
        return {
            "expected_known": self.expected_known,
            "topics": {t: {"read": self.read.get(t, 0), "expected": self.expected_count(t), "lost": self.lost(t)}
                       for t in topics},
            "chunks": {"total": self.chunks_total if self.chunks_total_known else None,
                       "unreadable": self.chunks_unreadable, "partly_read": self.chunks_partial},
            "bytes_unreadable": self.bytes_unreadable,
            "bytes_missing": self.bytes_missing,
            "notes": list(self.notes),
        }

    def lines(self) -> list[str]:
        """The damage report as a block of text lines (for stderr)."""
        d = self.to_dict()
        total = d["chunks"]["total"]
        out = ["damaged bag: " + note for note in self.notes]
        of = f" of {total}" if total is not None else ""
        unknown = "" if total is not None else " (how many the bag held is unknown)"
        missing = f", at least {self.bytes_missing} missing (cut off)" if self.bytes_missing else ""
        out.append(f"  chunks: {self.chunks_unreadable}{of} unreadable, {self.chunks_partial} partly read{unknown}; "
                   f"bytes: {self.bytes_unreadable} unreadable{missing}")
        out.append(f"  {'topic':30s} {'read':>6s} {'expected':>9s} {'lost':>6s}")
        for t, c in d["topics"].items():
            q = "?" if c["expected"] is None else ""
            out.append(f"  {t:30s} {c['read']:6d} {q or c['expected']:>9} {q or c['lost']:>6}")
        if not self.expected_known:
            out.append("  (no statistics survive: how many messages the lost part held, and on which topics, is unknown)")
        return out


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
    loss: BagDamage = field(default_factory=BagDamage, repr=False)  # filled while reading

    def add_damage(self, note: str) -> None:
        """Record that part of the file could not be read."""
        self.truncated = True
        self.damage.append(note)
        self.notes.append(note)
        self.loss.notes.append(note)

    def damage_report(self) -> BagDamage | None:
        """What the damage cost, per topic and chunk; None for an intact bag."""
        return self.loss if self.damage else None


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


# MCAP record opcodes (MCAP specification, "Records").
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_OP_CHUNK_INDEX, _OP_STATISTICS = 0x08, 0x0B
_COMPRESSIONS = ("", "zstd", "lz4")
_FOOTER_SIZE = 9 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
# Largest block of each codec: after a decode error, the block before it may hold undetected garbage.
_SALVAGE_MARGIN = {"zstd": 128 * 1024, "lz4": 4 * 1024 * 1024}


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

    def count_map(self) -> dict[int, int]:
        """A Map<uint16, uint64> (channel id -> count or offset)."""
        (n,) = self.unpack("<I")
        entries = self.take(n)
        return {k: v for k, v in struct.iter_unpack("<HQ", entries)} if n % 10 == 0 else {}

    def rest(self) -> memoryview:
        out = self.body[self.pos :]
        self.pos = len(self.body)
        return out


@dataclass
class _File:
    """Reading state of one .mcap file."""

    path: Path
    schemas: dict[int, tuple[str, str]] = field(default_factory=dict)  # id -> (name, encoding)
    schema_data: dict[int, bytes] = field(default_factory=dict)
    channels: dict[int, tuple[str, int, str]] = field(default_factory=dict)  # id -> (topic, schema id, encoding)
    seen: dict[int, int] = field(default_factory=dict)  # channel id -> message records read
    expected: dict[int, int] | None = None  # channel id -> messages per the Statistics record
    chunk_starts: list[int] = field(default_factory=list)  # from the chunk indexes
    chunks_seen: int = 0
    data_end: int = 0  # where the data section ends (the summary, the footer, or the end of a cut file)
    footer: bool = False


@dataclass
class _ChunkHeader:
    start_ns: int
    end_ns: int
    size: int  # uncompressed
    crc: int
    compression: str
    data: memoryview  # the compressed records present in the file
    end: int  # file offset where the record ends (may lie past a cut file's end)
    missing: int  # bytes of the record past the end of a cut file


def _chunk_header(buf: memoryview, pos: int, cut_file: bool) -> _ChunkHeader | None:
    """The chunk record at `pos` if its header is self-consistent (resynchronisation relies on this)."""
    fixed = 9 + 8 + 8 + 8 + 4 + 4
    if buf[pos] != _OP_CHUNK or pos + fixed > len(buf):
        return None
    length, start_ns, end_ns, size, crc, comp_len = struct.unpack("<QQQQII", buf[pos + 1 : pos + fixed])
    if comp_len > 4 or pos + fixed + comp_len + 8 > len(buf):
        return None
    compression = bytes(buf[pos + fixed : pos + fixed + comp_len]).decode("ascii", errors="replace")
    (n,) = struct.unpack("<Q", buf[pos + fixed + comp_len : pos + fixed + comp_len + 8])
    begin = pos + fixed + comp_len + 8
    if compression not in _COMPRESSIONS or length != begin - pos - 9 + n or start_ns > end_ns:
        return None
    if begin + n > len(buf) and not cut_file:
        return None
    missing = max(0, begin + n - len(buf))
    return _ChunkHeader(start_ns, end_ns, size, crc, compression, buf[begin : begin + n], begin + n, missing)


def _inflate(compression: str, data: memoryview, size: int) -> tuple[bytes, str | None]:
    """A chunk's decompressed records, or as much as decodes before corruption or a cut, and the error."""
    if compression == "":
        return bytes(data), None
    try:
        if compression == "zstd":
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size), None
        return lz4.frame.decompress(data), None
    except (RuntimeError, zstandard.ZstdError, ValueError):
        pass  # cut or corrupt: decode piecewise to keep the prefix
    dec = zstandard.ZstdDecompressor().decompressobj() if compression == "zstd" else lz4.frame.LZ4FrameDecompressor()
    out = bytearray()
    try:
        for i in range(0, len(data), 1 << 16):
            out += dec.decompress(bytes(data[i : i + (1 << 16)]))
            if getattr(dec, "eof", False):
                break
    except (RuntimeError, zstandard.ZstdError, ValueError) as exc:
        return bytes(out), str(exc) or type(exc).__name__
    return bytes(out), None


def _read_summary(buf: memoryview, f: _File, bag: RawBag) -> None:
    """Schemas, channels, statistics and chunk offsets from the summary section, when the footer is intact."""
    pos = len(buf) - len(MCAP_MAGIC) - _FOOTER_SIZE
    f.data_end = len(buf)
    if pos < len(MCAP_MAGIC) or bytes(buf[-len(MCAP_MAGIC) :]) != MCAP_MAGIC or buf[pos] != _OP_FOOTER:
        return
    length, start, _offsets, crc = struct.unpack("<QQQI", buf[pos + 1 : pos + _FOOTER_SIZE])
    if length != 20 or start > pos:
        return
    f.footer, f.data_end = True, pos
    if start == 0:
        return  # a complete file without a summary
    if crc != 0 and zlib.crc32(buf[start : pos + _FOOTER_SIZE - 4]) != crc:
        bag.add_damage(f"{f.path.name}: summary section fails its CRC (ignored: how many messages the bag held is unknown)")
        return
    f.data_end = start
    for opcode, body, complete, _ in _records(buf[start:pos], 0):
        if not complete:
            break
        cur = _Cursor(body)
        try:
            if opcode == _OP_STATISTICS:
                cur.unpack("<QHIIIIQQ")
                f.expected = cur.count_map()
            elif opcode == _OP_CHUNK_INDEX:
                f.chunk_starts.append(cur.unpack("<QQQ")[2])
            else:
                _handle(f, opcode, body, bag)
        except (_Truncated, UnicodeDecodeError):
            continue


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


def _resync(raw: bytes, buf: memoryview, pos: int, f: _File) -> int:
    """Offset of the next plausible chunk (or the data section's end) after `pos`."""
    cut_file = not f.footer
    p = pos
    while True:
        p = raw.find(b"\x06", p + 1, f.data_end)
        if p < 0:
            return f.data_end
        if _chunk_header(buf, p, cut_file) is not None:
            return p


def _read_one_file(path: Path, bag: RawBag) -> None:
    raw = path.read_bytes()
    buf = memoryview(raw)
    if bytes(buf[: len(MCAP_MAGIC)]) != MCAP_MAGIC:
        raise BagError(f"{path}: not an MCAP file (bad magic bytes; expected an .mcap written by rosbag2)")
    f = _File(path)
    damage_before = len(bag.damage)
    _read_summary(buf, f, bag)
    pos, trusted = len(MCAP_MAGIC), True
    while pos < f.data_end:
        chunk = _chunk_header(buf, pos, not f.footer)
        if chunk is not None:
            _read_chunk(f, pos, chunk, bag)
            pos, trusted = chunk.end, True
            continue
        if pos + 9 <= f.data_end and trusted and buf[pos] in range(0x01, 0x10) and buf[pos] != _OP_CHUNK:
            (length,) = struct.unpack("<Q", buf[pos + 1 : pos + 9])
            if pos + 9 + length <= f.data_end:
                if buf[pos] in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                    _handle(f, buf[pos], buf[pos + 9 : pos + 9 + length], bag)
                pos += 9 + length
                continue
        nxt = _resync(raw, buf, pos, f)
        _skipped(f, pos, nxt, bag)
        pos, trusted = nxt, False
    _account(f, len(buf), damage_before, bag)


def _skipped(f: _File, pos: int, nxt: int, bag: RawBag) -> None:
    lost = [s for s in f.chunk_starts if pos <= s < nxt]
    bag.loss.bytes_unreadable += nxt - pos
    bag.loss.chunks_unreadable += len(lost)
    f.chunks_seen += len(lost)
    where = f"; {len(lost)} chunks in it lost" if lost else ""
    bag.add_damage(f"{f.path.name}: bytes {pos}..{nxt} unreadable (no complete, valid record there), skipped{where}")


def _read_chunk(f: _File, pos: int, chunk: _ChunkHeader, bag: RawBag) -> None:
    """The messages of one chunk; a corrupt chunk costs what decodes after the damage, a failing CRC all of it."""
    f.chunks_seen += 1
    cut = chunk.missing > 0
    inner, error = _inflate(chunk.compression, chunk.data, chunk.size)
    where = f"chunk at byte {pos} (log times {chunk.start_ns}..{chunk.end_ns} ns)"
    usable, problem = len(inner), None
    if cut:
        bag.loss.bytes_missing += chunk.missing
        problem = (f"the file ends inside {where}, {chunk.missing} of its bytes missing: "
                   f"{len(inner)} of its {chunk.size} decompressed bytes decoded")
    elif error is not None and len(inner) < chunk.size:
        usable = max(0, len(inner) - _SALVAGE_MARGIN.get(chunk.compression, 0))
        problem = f"{where} is corrupt ({error}) after {len(inner)} of its {chunk.size} bytes"
    elif error is not None or len(inner) != chunk.size or (chunk.crc != 0 and zlib.crc32(inner) != chunk.crc):
        usable, problem = 0, f"{where} fails its CRC"
    before = sum(f.seen.values())
    for op, rec, complete, offset in _records(memoryview(inner), 0):
        if not complete or offset + 9 + len(rec) > usable or op not in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
            break
        _handle(f, op, rec, bag)
    if problem is None:
        return
    got = sum(f.seen.values()) - before
    if got:
        bag.loss.chunks_partial += 1
        how = "the cut" if cut else "the damage (unverified: the CRC covers the whole chunk)"
        bag.add_damage(f"{f.path.name}: {problem}; {got} messages before {how} recovered, the rest lost")
    else:
        bag.loss.chunks_unreadable += 1
        bag.loss.bytes_unreadable += len(chunk.data)
        bag.add_damage(f"{f.path.name}: {problem}; its messages are lost")


def _handle(f: _File, opcode: int, body: memoryview, bag: RawBag) -> None:
    cur = _Cursor(body)
    try:
        if opcode == _OP_SCHEMA:
            (sid,) = cur.unpack("<H")
            name, encoding = cur.string(), cur.string()
            (n,) = cur.unpack("<I")
            f.schemas[sid] = (name, encoding)
            f.schema_data[sid] = bytes(cur.take(n))
        elif opcode == _OP_CHANNEL:
            cid, sid = cur.unpack("<HH")
            topic, message_encoding = cur.string(), cur.string()
            f.channels[cid] = (topic, sid, message_encoding)
        elif opcode == _OP_MESSAGE:
            cid, _sequence, log_time, _publish_time = cur.unpack("<HIQQ")
            f.seen[cid] = f.seen.get(cid, 0) + 1
            _add_message(f, cid, log_time, bytes(cur.rest()), bag)
    except (_Truncated, UnicodeDecodeError):
        bag.add_damage(f"{f.path.name}: malformed record (opcode {opcode}) skipped")


def _add_message(f: _File, cid: int, log_time: int, data: bytes, bag: RawBag) -> None:
    channel = f.channels.get(cid)
    if channel is None:
        key = (f.path.name, cid)
        bag.unknown_channel_counts[key] = bag.unknown_channel_counts.get(key, 0) + 1
        return
    topic, sid, message_encoding = channel
    name, encoding = f.schemas.get(sid, ("", ""))
    if message_encoding != "cdr" or encoding != "ros2msg":
        note = f"{f.path.name}: topic {topic} is {encoding or 'schemaless'}/{message_encoding}, not ros2msg/cdr (skipped)"
        if note not in bag.notes:
            bag.notes.append(note)
        return
    bag.schema_text.setdefault(name, f.schema_data[sid].decode("utf-8", errors="replace"))
    bag.topic_types.setdefault(topic, name)
    bag.messages.append(BagMessage(topic, name, int(log_time), data))


def _account(f: _File, size: int, damage_before: int, bag: RawBag) -> None:
    """Per-topic read / expected counts of one file into bag.loss; the notes a missing footer or count deserves."""
    name = f.path.name
    topic = lambda cid: f.channels[cid][0] if cid in f.channels else f"<channel {cid}>"  # noqa: E731
    read = {topic(cid): n for cid, n in f.seen.items()}
    if not f.footer:
        last = max((m.log_time_ns for m in bag.messages), default=None) if read else None
        at = f", the last at log time {last} ns" if last is not None else ""
        bag.add_damage(
            f"{name}: truncated ({size} bytes, no MCAP footer, so no statistics): {sum(read.values())} messages "
            f"recovered{at}; what followed the cut, and on which topics, is unknown"
        )
    elif f.expected is not None:
        short = {topic(c): (f.seen.get(c, 0), n) for c, n in f.expected.items() if f.seen.get(c, 0) < n}
        if short and len(bag.damage) == damage_before:
            bag.add_damage(f"{name}: fewer messages than its statistics list: " + ", ".join(
                f"{t} {got} of {n}" for t, (got, n) in sorted(short.items())))
    damaged = len(bag.damage) > damage_before
    expected = {topic(c): n for c, n in f.expected.items()} if f.expected is not None else None
    if expected is None and damaged:
        bag.loss.expected_known = False
    for t, n in (expected if expected is not None else read).items():
        bag.loss.expected[t] = bag.loss.expected.get(t, 0) + n
    for t, n in read.items():
        bag.loss.read[t] = bag.loss.read.get(t, 0) + n
    n_chunks = len(f.chunk_starts) if f.chunk_starts else (None if damaged else f.chunks_seen)
    if n_chunks is None:
        bag.loss.chunks_total_known = False
    else:
        bag.loss.chunks_total += n_chunks
    for (file, cid), count in bag.unknown_channel_counts.items():
        if file == name:
            bag.notes.append(f"{name}: {count} messages on unknown channel {cid} skipped (its Channel record is lost)")

def read_raw_bag(path: str | os.PathLike) -> RawBag:
    """Every readable message of a bag (file or rosbag2 directory) in log-time order, plus damage notes.

    Raises:
        BagError: one line when the path is no bag, or is so damaged that no message could be read.
    """
    bag = RawBag()
    for file in bag_files(path):
        _read_one_file(file, bag)
    if bag.damage and not bag.messages:
        raise BagError(f"{path}: unreadable, no message could be read ({'; '.join(bag.damage)})")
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
