"""ROS 1 bags whose index is missing or damaged (a recording cut off): their whole records.

A ROS 1 bag (format 2.0, wiki.ros.org/Bags/Format/2.0) writes its index when it is closed,
so a recording that was cut off has none, and ``rosbags`` refuses it. Its records can still
be read in file order: after the ``#ROSBAG V2.0`` line, each record is a ``uint32`` header
length, the header (fields ``uint32`` length, ``name=value``, with ``op`` the record type),
a ``uint32`` data length and the data. Chunks (``op`` 5) hold connection (7) and message
(2) records, stored plain, ``bz2`` or ``lz4``-compressed.

- A top-level record is taken when its header parses, names a known ``op``, and it ends
  inside the file. A record whose header parses but whose data runs past the end, or a
  header cut by the end, is the cut-off tail. Anything else is a damaged stretch
  (:mod:`fieldsense.io.logs.resync`: resynchronised where :data:`~fieldsense.io.logs.
  resync.CHAIN` records follow, counted and reported with its byte offset). So a length
  damaged into a huge one in the middle of a file ends the reading there (reported).
- A chunk cut off at the end is decompressed as far as it goes and its whole records are
  read; the rest of it is left out.
- Message types come from the connections' own definitions (as ``rosbags`` reads them),
  messages are returned in time order like ``AnyReader``'s.
"""

from __future__ import annotations

import bz2
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from fieldsense.io.logs.resync import Damage, find_resync

MAGIC = b"#ROSBAG V2.0\n"
OPS = frozenset({2, 3, 4, 5, 6, 7})
"""Record types: message data, bag header, index data, chunk, chunk info, connection."""
MESSAGE, CHUNK, CONNECTION = 2, 5, 7
MAX_HEADER = 1 << 20


@dataclass(frozen=True)
class Connection:
    """A topic's connection, as ``AnyReader`` gives it (the fields ``_read`` uses)."""

    id: int
    topic: str
    msgtype: str
    msgdef: str


@dataclass(frozen=True)
class _Record:
    header: dict[str, bytes]
    data: bytes
    end: int


def _fields(buf: bytes) -> dict[str, bytes] | None:
    """``name=value`` fields behind ``uint32`` lengths; None when they do not tile ``buf``."""
    out: dict[str, bytes] = {}
    at = 0
    while at < len(buf):
        if at + 4 > len(buf):
            return None
        size = int.from_bytes(buf[at : at + 4], "little")
        field = buf[at + 4 : at + 4 + size]
        if len(field) != size or b"=" not in field:
            return None
        name, _, value = field.partition(b"=")
        out[name.decode("latin-1")] = value
        at += 4 + size
    return out


def _record(data: bytes, ofs: int) -> _Record | None:
    """The record at ``ofs`` if it is whole and plausible (module docstring)."""
    n = len(data)
    if ofs + 4 > n:
        return None
    hlen = int.from_bytes(data[ofs : ofs + 4], "little")
    if hlen > MAX_HEADER or ofs + 8 + hlen > n:
        return None
    header = _fields(data[ofs + 4 : ofs + 4 + hlen])
    if header is None or len(header.get("op", b"")) != 1 or header["op"][0] not in OPS:
        return None
    dlen = int.from_bytes(data[ofs + 4 + hlen : ofs + 8 + hlen], "little")
    end = ofs + 8 + hlen + dlen
    if end > n:
        return None
    return _Record(header, data[ofs + 8 + hlen : end], end)


def _runs_past_end(data: bytes, ofs: int) -> bool:
    """Whether a plausible record header at ``ofs`` declares data past the end of the file
    (a cut-off record: its bytes, or a chunk's records, must not be taken for top-level
    records when resynchronising)."""
    n = len(data)
    hlen = int.from_bytes(data[ofs : ofs + 4], "little") if ofs + 4 <= n else 0
    if not 0 < hlen <= MAX_HEADER:
        return ofs + 4 > n
    if ofs + 8 + hlen > n:
        return True
    header = _fields(data[ofs + 4 : ofs + 4 + hlen])
    return header is not None and len(header.get("op", b"")) == 1


class Salvage:
    """The connections and messages of a ROS 1 bag's whole records, and the damage."""

    def __init__(self, data: bytes) -> None:
        self.connections: list[Connection] = []
        self._by_id: dict[int, Connection] = {}
        self._messages: list[tuple[int, int, bytes]] = []  # time ns, connection id, raw
        self.damage = Damage()
        self._walk(data)

    def _walk(self, data: bytes) -> None:
        n, ofs = len(data), len(MAGIC)

        def step(at: int) -> int:
            rec = _record(data, at)
            return 0 if rec is None else rec.end - at

        while ofs < n:
            rec = _record(data, ofs)
            if rec is not None:
                self._take(rec, rec.end - len(rec.data))
                ofs = rec.end
                continue
            resume = None if _runs_past_end(data, ofs) else find_resync(data, ofs + 1, step)
            if resume is None:
                self._tail(data, ofs)
                return
            self.damage.add(ofs, resume - ofs, "a damaged record, skipped", 1)
            ofs = resume

    def _tail(self, data: bytes, ofs: int) -> None:
        """The cut-off end: the whole records of a cut chunk, if it is one."""
        read, start = 0, ofs
        hlen = int.from_bytes(data[ofs : ofs + 4], "little") if ofs + 4 <= len(data) else 0
        header = _fields(data[ofs + 4 : ofs + 4 + hlen]) if 0 < hlen <= MAX_HEADER else None
        if header is not None and header.get("op") == bytes([CHUNK]):
            read, used = self._chunk(header, data[ofs + 8 + hlen :], ofs + 8 + hlen, cut=True)
            if header.get("compression", b"none") == b"none":
                start = ofs + 8 + hlen + used  # the chunk's whole records were read
        what = "a cut-off last record" + (
            f" (in a chunk at byte {ofs}, whose {read} whole records were read)" if read else ""
        )
        self.damage.add(start, len(data) - start, what, 1)

    def _take(self, rec: _Record, at: int = -1) -> None:
        """Take a record; ``at``: the file offset of its data (-1 inside a chunk)."""
        op = rec.header["op"][0]
        if op == CHUNK:
            self._chunk(rec.header, rec.data, at)
        elif op == CONNECTION:
            self._connection(rec)
        elif op == MESSAGE:
            self._message(rec)

    def _chunk(
        self, header: dict[str, bytes], body: bytes, where: int, cut: bool = False
    ) -> tuple[int, int]:
        """Read a chunk's whole records, resynchronising past damaged ones: their number,
        and the bytes up to the end of the last one. ``where``: the file offset of ``body``;
        ``cut``: the chunk is the file's cut-off tail (its end is reported by the caller)."""
        compression = header.get("compression", b"none").decode("latin-1")
        inner = _decompress(compression, body)
        plain = compression == "none"

        def step(at: int) -> int:
            rec = _record(inner, at)
            return 0 if rec is None else rec.end - at

        at, count, previous = 0, 0, -1  # previous: start of the last record taken
        while at < len(inner):
            rec = _record(inner, at)
            if rec is not None:
                taken = len(self._messages)
                self._take(rec)
                previous = at if len(self._messages) > taken else -1
                at, count = rec.end, count + 1
                continue
            resume = find_resync(inner, at + 1, step)
            if resume is None and cut:
                break
            begin = at
            if previous >= 0:  # the message in front did not end where a record starts
                self._messages.pop()
                begin, count = previous, count - 1
            stop = len(inner) if resume is None else resume
            what = "a damaged record in a chunk" + ("" if plain else f" ({compression}, at {at})")
            self.damage.add(where + begin if plain else where, stop - begin, what, 1 + (begin < at))
            if resume is None:
                break
            at, previous = resume, -1
        return count, at

    def _connection(self, rec: _Record) -> None:
        fields = _fields(rec.data) or {}
        conn = int.from_bytes(rec.header.get("conn", b"\0\0\0\0")[:4], "little")
        if conn in self._by_id:
            return
        connection = Connection(
            conn,
            rec.header.get("topic", b"").decode("utf-8", "replace"),
            _ros2_name(fields.get("type", b"").decode("utf-8", "replace")),
            fields.get("message_definition", b"").decode("utf-8", "replace"),
        )
        self._by_id[conn] = connection
        self.connections.append(connection)

    def _message(self, rec: _Record) -> None:
        conn = int.from_bytes(rec.header.get("conn", b"\0\0\0\0")[:4], "little")
        time = rec.header.get("time", b"")
        if len(time) != 8:
            return
        sec, nsec = struct.unpack("<II", time)
        self._messages.append((sec * 1_000_000_000 + nsec, conn, rec.data))

    @property
    def topics(self) -> dict[str, Connection]:
        return {c.topic: c for c in self.connections}

    def messages(self, connections: list[Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        """Messages of ``connections`` in time order (ties in file order)."""
        wanted = {c.id for c in connections}
        order = sorted(
            (m for m in enumerate(self._messages) if m[1][1] in wanted and m[1][1] in self._by_id),
            key=lambda m: (m[1][0], m[0]),
        )
        for _, (t, conn, raw) in order:
            yield self._by_id[conn], t, raw


class SalvageReader:
    """What ``rosbag._read`` needs of ``AnyReader``, over a :class:`Salvage`."""

    def __init__(self, salvage: Salvage, store: Any) -> None:
        from rosbags.typesys import get_types_from_msg

        self.salvage = salvage
        self.store = store
        types: dict[str, Any] = {}
        for c in salvage.connections:
            if c.msgdef and c.msgtype not in store.types:
                types.update(get_types_from_msg(c.msgdef, c.msgtype))
        if types:
            store.register(types)
        self.topics = salvage.topics
        self.connections = salvage.connections
        self._decoded: Any = None

    def messages(self, connections: list[Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        """The messages that decode (the others are counted as damage and skipped)."""
        from rosbags.serde import SerdeError

        for connection, t, raw in self.salvage.messages(connections):
            try:
                self._decoded = self.store.deserialize_ros1(raw, connection.msgtype)
            except (SerdeError, ValueError, IndexError, struct.error, UnicodeDecodeError):
                what = f"a message of {connection.topic} at {t} ns that does not decode"
                self.salvage.damage.add_unplaced(len(raw), what, 1)
                continue
            yield connection, t, raw

    def deserialize(self, raw: bytes, msgtype: str) -> Any:
        """The message just yielded by :meth:`messages`, decoded."""
        return self._decoded


def _ros2_name(msgtype: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type`` (the names ``rosbags`` uses)."""
    pkg, sep, name = msgtype.partition("/")
    return f"{pkg}/msg/{name}" if sep and "/" not in name else msgtype


def _decompress(compression: str, body: bytes) -> bytes:
    """A chunk's records; of a cut chunk, what decompresses of it."""
    if compression == "none":
        return body
    if compression == "bz2":
        try:
            return bz2.BZ2Decompressor().decompress(body)
        except (OSError, EOFError, ValueError):
            return b""
    if compression == "lz4":
        import lz4.frame

        try:
            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(body))
        except RuntimeError:
            return b""
    return b""
