"""ROS 2 MCAP storage files cut off or damaged: their whole records, read in file order.

An MCAP file (mcap.dev/spec, version 0) is the magic ``\\x89MCAP0\\r\\n``, then records of a
``uint8`` opcode, a ``uint64`` little-endian content length and the content, ending in a
summary and a footer, which a recording cut off lacks (``rosbags`` then refuses it). The
records read here (strings are ``uint32``-length-prefixed UTF-8):

- Schema (``0x03``): ``uint16`` id, name (the ROS type), encoding, ``uint32``-prefixed data;
- Channel (``0x04``): ``uint16`` id, ``uint16`` schema id, topic, message encoding, metadata;
- Message (``0x05``): ``uint16`` channel id, ``uint32`` sequence, ``uint64`` log time (ns,
  the receive time), ``uint64`` publish time, the serialised message (the rest);
- Chunk (``0x06``): ``uint64`` start and end times, ``uint64`` uncompressed size, ``uint32``
  CRC-32 of the uncompressed records (0: none), compression (``''``, ``'zstd'``, ``'lz4'``),
  ``uint64``-prefixed records, which are again Schema, Channel and Message records;
- Data End (``0x0F``) ends the data section (what follows is the summary).

Rules, as for ROS 1 bags (:mod:`fieldsense.io.logs.rosbag1_salvage`):

- A record is taken when its opcode is one of the specification's, it ends inside the file
  (or chunk) and, for the records read, its content parses. A record whose declared end lies
  past the end of the file is the cut-off tail; anything else is a damaged stretch,
  resynchronised where :data:`~fieldsense.io.logs.resync.CHAIN` records follow, counted and
  reported with its byte offset (in a compressed chunk: the chunk's offset and the offset in
  its decompressed records).
- A cut chunk is decompressed as far as it goes and its whole records are read; so is a
  whole chunk whose compressed data stop decompressing (the uncompressed bytes missing are
  reported). A chunk of another compression is left out and reported.
- A whole chunk whose CRC-32 is given and does not match is left out with all its records
  (its damage cannot be placed, so none of its values is trusted).
- Messages are decoded by ``rosbags``' CDR deserialiser (:class:`Ros2SalvageReader`); one
  that does not decode is counted and skipped. Messages come in log-time order.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from contextlib import suppress
from dataclasses import dataclass, field
from typing import Any

from fieldsense.io.logs.resync import Damage, find_resync

MAGIC = b"\x89MCAP0\r\n"
OPS = frozenset(range(0x01, 0x10))
"""The specification's opcodes: Header ... Data End."""
SCHEMA, CHANNEL, MESSAGE, CHUNK, DATA_END = 0x03, 0x04, 0x05, 0x06, 0x0F
NAMES = {
    0x01: "Header", 0x02: "Footer", 0x07: "Message Index", 0x08: "Chunk Index",
    0x09: "Attachment", 0x0A: "Attachment Index", 0x0B: "Statistics", 0x0C: "Metadata",
    0x0D: "Metadata Index", 0x0E: "Summary Offset", 0x0F: "Data End",
}  # fmt: skip
"""The specification's names of the records that hold no messages."""
PIECE = 1 << 12
"""Bytes fed to a decompressor at a time, so that a damaged stream gives what came before."""


@dataclass(frozen=True)
class Connection:
    """A channel, as ``AnyReader`` gives a connection (the fields ``rosbag._read`` uses)."""

    id: int
    topic: str
    msgtype: str
    msgdef: str
    encoding: str = "ros2msg"


@dataclass
class Walk:
    """What a walk over records found: schemas, connections, messages and the damage."""

    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    connections: list[Connection] = field(default_factory=list)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)  # time, channel, raw
    damage: Damage = field(default_factory=Damage)


def _string(buf: bytes, at: int) -> tuple[str, int]:
    """The length-prefixed string at ``at`` and the offset behind it (ValueError if cut)."""
    if at + 4 > len(buf):
        raise ValueError("cut string")
    size = int.from_bytes(buf[at : at + 4], "little")
    if at + 4 + size > len(buf):
        raise ValueError("cut string")
    return buf[at + 4 : at + 4 + size].decode("utf-8"), at + 4 + size


def _parses(op: int, body: bytes, channels: dict[int, Connection]) -> bool:
    """Whether the content of a record read here has its layout (module docstring)."""
    try:
        if op == SCHEMA:
            _, at = _string(body, 2)
            _, at = _string(body, at)
            return at + 4 + int.from_bytes(body[at : at + 4], "little") == len(body)
        if op == CHANNEL:
            _, at = _string(body, 4)
            _, at = _string(body, at)
            return at + 4 + int.from_bytes(body[at : at + 4], "little") == len(body)
        if op == MESSAGE:
            return len(body) >= 22 and int.from_bytes(body[:2], "little") in channels
        if op == CHUNK:
            _, at = _string(body, 28)
            return at + 8 <= len(body)
    except (ValueError, UnicodeDecodeError):
        return False
    return True


class Salvage:
    """The whole records of an MCAP file (module docstring)."""

    def __init__(self, data: bytes) -> None:
        self.walk = Walk()
        self._channels: dict[int, Connection] = {}
        self._walk_top(data)

    @property
    def damage(self) -> Damage:
        return self.walk.damage

    def _record(self, buf: bytes, at: int) -> tuple[int, bytes, int] | None:
        """``(opcode, content, end)`` of the record taken at ``at``, or None."""
        if at + 9 > len(buf) or buf[at] not in OPS:
            return None
        end = at + 9 + int.from_bytes(buf[at + 1 : at + 9], "little")
        if end > len(buf):
            return None
        body = buf[at + 9 : end]
        return (buf[at], body, end) if _parses(buf[at], body, self._channels) else None

    def _step(self, buf: bytes) -> Any:
        def step(at: int) -> int:
            rec = self._record(buf, at)
            return 0 if rec is None else rec[2] - at

        return step

    def _walk_top(self, data: bytes) -> None:
        n, ofs = len(data), len(MAGIC)
        while ofs < n:
            rec = self._record(data, ofs)
            if rec is not None:
                op, body, end = rec
                if op == DATA_END:
                    if not data.endswith(MAGIC) or n - end < 8 + 9:
                        what = "the summary after Data End, cut off (no footer); not read"
                        self.damage.add(end, n - end, what, 0)
                    return
                if op == CHUNK:
                    self._chunk(body, end - len(body), cut=False)
                else:
                    self._take(op, body)
                ofs = end
                continue
            cut = ofs + 9 > n or (data[ofs] in OPS and self._runs_past(data, ofs))
            resume = None if cut else find_resync(data, ofs + 1, self._step(data))
            if resume is None:
                self._tail(data, ofs)
                return
            self.damage.add(ofs, resume - ofs, "a damaged record, skipped", 1)
            ofs = resume
        what = "the end of the file, cut off after a whole record (no Data End, no footer)"
        self.damage.add(n, 0, what, 0)

    @staticmethod
    def _runs_past(data: bytes, ofs: int) -> bool:
        return ofs + 9 + int.from_bytes(data[ofs + 1 : ofs + 9], "little") > len(data)

    def _tail(self, data: bytes, ofs: int) -> None:
        """The cut-off end: the whole records of a cut chunk, if it is one."""
        start, read = ofs, 0
        if data[ofs] == CHUNK and ofs + 9 <= len(data):
            read, used = self._chunk(data[ofs + 9 :], ofs + 9, cut=True)
            if used >= 0:  # an uncompressed chunk: its whole records are file bytes
                start = used
        what = "a cut-off last record" + (
            f" (in a chunk at byte {ofs}, whose {read} whole records were read)" if read else ""
        )
        data_record = ofs + 9 > len(data) or data[ofs] in (SCHEMA, CHANNEL, MESSAGE, CHUNK)
        if not data_record:
            name = NAMES.get(data[ofs], f"opcode {data[ofs]:#04x}")
            what = f"a cut-off last record ({name}, no messages in it)"
        self.damage.add(start, len(data) - start, what, int(data_record))

    def _take(self, op: int, body: bytes) -> None:
        if op == SCHEMA:
            key = int.from_bytes(body[:2], "little")
            name, at = _string(body, 2)
            encoding, at = _string(body, at)
            size = int.from_bytes(body[at : at + 4], "little")
            text = body[at + 4 : at + 4 + size].decode("utf-8", "replace")
            self.walk.schemas.setdefault(key, (name, encoding, text))
        elif op == CHANNEL:
            key, schema = struct.unpack_from("<HH", body)
            topic, at = _string(body, 4)
            encoding, _ = _string(body, at)
            if key in self._channels or encoding != "cdr":
                return  # a repeated channel, or one ``rosbags`` cannot decode
            name, kind, text = self.walk.schemas.get(schema, ("", "ros2msg", ""))
            connection = Connection(key, topic, name, text, kind)
            self._channels[key] = connection
            self.walk.connections.append(connection)
        elif op == MESSAGE:
            channel, _, log_time = struct.unpack_from("<HIQ", body)
            self.walk.messages.append((log_time, channel, body[22:]))

    def _chunk(self, body: bytes, where: int, cut: bool) -> tuple[int, int]:
        """Read a chunk's whole records: their number, and (uncompressed) the file offset
        behind the last one read (-1 if compressed). ``where``: the file offset of ``body``."""
        if len(body) < 32:
            return 0, -1
        crc = int.from_bytes(body[24:28], "little")
        try:
            compression, at = _string(body, 28)
        except (ValueError, UnicodeDecodeError):
            return 0, -1
        inner = _decompress(compression, body[at + 8 :])
        plain = compression == ""
        if inner is None:
            what = f"a chunk compressed with {compression!r}, which is not read"
            self.damage.add(where - 9, len(body) + 9, what, 1)
            return 0, -1
        if not cut and crc and zlib.crc32(inner) != crc:
            count = self._count_messages(inner)
            self.damage.add(where - 9, len(body) + 9, "a chunk whose CRC-32 fails, left out", count)
            return 0, -1
        size = int.from_bytes(body[16:24], "little")
        if not cut and not plain and len(inner) < size:
            what = f"the decompressed records of a chunk ({compression}) whose data stop "
            what += f"decompressing at {len(inner)} of {size} bytes; what came before is read"
            self.damage.add(where - 9, size - len(inner), what, 1)
        base = where + at + 8
        count, ofs, step = 0, 0, self._step(inner)
        while ofs < len(inner):
            rec = self._record(inner, ofs)
            if rec is not None:
                self._take(rec[0], rec[1])
                ofs, count = rec[2], count + 1
                continue
            resume = find_resync(inner, ofs + 1, step)
            if resume is None and cut:
                break
            stop = len(inner) if resume is None else resume
            what = "a damaged record in a chunk" + ("" if plain else f" ({compression}, at {ofs})")
            self.damage.add(base + ofs if plain else where - 9, stop - ofs, what, 1)
            if resume is None:
                break
            ofs = resume
        return count, base + ofs if plain else -1

    def _count_messages(self, inner: bytes) -> int:
        """Message records framed in a chunk's records (a lower bound of those lost)."""
        ofs, count = 0, 0
        while ofs + 9 <= len(inner) and inner[ofs] in OPS:
            count += inner[ofs] == MESSAGE
            ofs += 9 + int.from_bytes(inner[ofs + 1 : ofs + 9], "little")
        return max(count, 1)

    @property
    def connections(self) -> list[Connection]:
        return self.walk.connections

    @property
    def topics(self) -> dict[str, Connection]:
        return {c.topic: c for c in self.walk.connections}

    def messages(self, connections: list[Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        """Messages of ``connections`` in log-time order (ties in file order)."""
        by_id = {c.id: c for c in connections}
        order = sorted(
            (m for m in enumerate(self.walk.messages) if m[1][1] in by_id),
            key=lambda m: (m[1][0], m[0]),
        )
        for _, (t, channel, raw) in order:
            yield by_id[channel], t, raw


def _decompress(compression: str, body: bytes) -> bytes | None:
    """A chunk's records; of a cut or damaged stream, what decompresses before the damage
    (None: an unknown compression)."""
    if compression == "":
        return body
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found,unused-ignore]
        except ImportError:
            from backports import zstd  # type: ignore[no-redef,unused-ignore]
        decompressor: Any = zstd.ZstdDecompressor()
        errors: tuple[type[Exception], ...] = (zstd.ZstdError, EOFError)
    elif compression == "lz4":
        import lz4.frame

        decompressor = lz4.frame.LZ4FrameDecompressor()
        errors = (RuntimeError, EOFError)
    else:
        return None
    out: list[bytes] = []
    for at in range(0, len(body), PIECE):
        try:
            out.append(bytes(decompressor.decompress(body[at : at + PIECE])))
        except errors:
            break
        if decompressor.eof:
            break
    return b"".join(out)


class Ros2SalvageReader:
    """What ``rosbag._read`` needs of ``AnyReader``, over salvaged ROS 2 records: types
    from the bag's own definitions where the typestore lacks them, CDR decoding."""

    def __init__(self, salvage: Any, store: Any) -> None:
        from rosbags.typesys import TypesysError, get_types_from_idl, get_types_from_msg

        self.salvage = salvage
        self.store = store
        types: dict[str, Any] = {}
        for c in salvage.connections:
            if c.msgdef and c.msgtype not in store.types:
                try:
                    if c.encoding == "ros2idl":
                        types.update(get_types_from_idl(c.msgdef))
                    else:
                        types.update(get_types_from_msg(c.msgdef, c.msgtype))
                except (TypesysError, ValueError, KeyError, IndexError):
                    continue  # a damaged definition: its messages do not decode
        if types:
            with suppress(TypesysError):  # a clashing definition: its messages fail
                store.register(types)
        self.topics = salvage.topics
        self.connections = salvage.connections
        self._decoded: Any = None

    def messages(self, connections: list[Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        """The messages that decode (the others are counted as damage and skipped)."""
        from rosbags.serde import SerdeError

        errors = (SerdeError, ValueError, IndexError, KeyError, TypeError, struct.error,
                  UnicodeDecodeError, OverflowError)  # fmt: skip
        for connection, t, raw in self.salvage.messages(connections):
            try:
                self._decoded = self.store.deserialize_cdr(raw, connection.msgtype)
            except errors:
                what = f"a message of {connection.topic} at {t} ns that does not decode"
                self.salvage.damage.add_unplaced(len(raw), what, 1)
                continue
            yield connection, t, raw

    def deserialize(self, raw: bytes, msgtype: str) -> Any:
        """The message just yielded by :meth:`messages`, decoded."""
        return self._decoded
