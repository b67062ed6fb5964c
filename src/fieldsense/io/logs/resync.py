"""Whole records of a cut-off or damaged binary log: DataFlash and ULog, resynchronised.

Field logs often end in a partial record (the power went, the card was pulled) and now and
then hold a damaged stretch. Both formats frame every record, so the whole ones can be
found again:

- **DataFlash** (ArduPilot, ``AP_Logger/LogStructure.h``): each record starts with ``0xA3
  0x95`` and a type byte, and has the length its ``FMT`` record gives. A record is taken
  when it starts with the header, its type has a format, and it ends inside the file.
- **ULog** (PX4, "ULog File Format"): a 16-byte file header, then messages behind a 3-byte
  header (``uint16`` payload size, ``uint8`` type). A message is taken when its type is one
  of the specification's, it ends inside the file and, for a data message ``'D'``, its
  subscription id was added before and its size is its format's.

Where a record is not taken, the reader looks for the next offset from which
:data:`CHAIN` records in a row are taken (or the records run exactly to the end of the
file); the bytes in between are a damaged stretch, reported with its byte offset. When no
such offset exists, the rest of the file is a cut-off tail. :func:`dataflash_records` and
:func:`ulog_records` return the whole records, concatenated in file order (what the
formats' own readers then read as an undamaged log), and the :class:`Damage`.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

CHAIN = 3
"""Records in a row that must be taken for the reader to resynchronise at an offset."""

DATAFLASH_HEAD = b"\xa3\x95"
FMT_TYPE, FMT_LENGTH = 0x80, 89
"""The DataFlash ``FMT`` record's type and length (``LogStructure.h``), known before any FMT."""

ULOG_HEADER = 16
ULOG_TYPES = frozenset(b"BFIMPQARDLCSO")
"""ULog message types of the specification (``'B'`` flag bits ... ``'O'`` dropout)."""
ULOG_SIZES = {
    "int8_t": 1, "uint8_t": 1, "int16_t": 2, "uint16_t": 2, "int32_t": 4, "uint32_t": 4,
    "int64_t": 8, "uint64_t": 8, "float": 4, "double": 8, "bool": 1, "char": 1,
}  # fmt: skip
"""Bytes of the ULog field types (the specification's table)."""


@dataclass
class Damage:
    """What a reader left out of a log.

    Parameters
    ----------
    bytes
        Bytes that belong to no whole record (damaged stretches and a cut-off tail).
    records
        Records lost: a cut-off last record; a damaged record; the record before a stretch
        of bytes that starts with no record header (its end did not lead to a record, so it
        is not trusted). A lower bound: a damaged stretch may have held more records.
    where
        One line per stretch: its byte offset, its length and what it was.
    """

    bytes: int = 0
    records: int = 0
    where: list[str] = field(default_factory=list)

    def add(self, offset: int, size: int, what: str, records: int) -> None:
        """Count a stretch of ``size`` bytes at ``offset`` that held ``records`` lost records."""
        self.bytes += size
        self.records += records
        self.where.append(f"{size} bytes at byte {offset}: {what}")

    def add_unplaced(self, size: int, what: str, records: int) -> None:
        """Count ``records`` lost records of ``size`` bytes whose offset is not known."""
        self.bytes += size
        self.records += records
        self.where.append(f"{size} bytes: {what}")

    def __bool__(self) -> bool:
        return self.bytes > 0


Step = Callable[[int], int]
"""The length of the record taken at an offset, or 0 when none is taken there."""


def _scan(
    data: bytes,
    start: int,
    step: Step,
    commit: Callable[[int, int], None],
    header: Callable[[int], bool],
) -> tuple[bytes, Damage]:
    """Walk records from ``start``: the bytes before it and the records taken, and the damage.

    ``commit(offset, length)`` is called for each record taken; ``header(offset)``: a record
    header starts there. A stretch that does not start with a header means that the record
    before it did not end where a record starts: that record is dropped with the stretch.
    """
    damage, ofs, n = Damage(), start, len(data)
    spans = [(0, start)]
    while ofs < n:
        length = step(ofs)
        if length:
            commit(ofs, length)
            spans.append((ofs, length))
            ofs += length
            continue
        lost = header(ofs)
        begin = ofs
        if not lost and len(spans) > 1:
            begin = spans.pop()[0]
        records = int(lost) + int(begin < ofs)
        resume = find_resync(data, ofs + 1, step)
        if resume is None:
            what = "a cut-off last record" if lost else "trailing bytes of no record"
            damage.add(begin, n - begin, what, records)
            break
        what = "damaged record" + "s" * (records > 1) if records else "bytes of no record"
        damage.add(begin, resume - begin, f"{what}, skipped", records)
        ofs = resume
    return b"".join(data[o : o + k] for o, k in spans), damage


def find_resync(data: bytes, ofs: int, step: Step) -> int | None:
    """The first offset from ``ofs`` at which :data:`CHAIN` records are taken in a row."""
    n = len(data)
    for cand in range(ofs, n):
        at, taken = cand, 0
        while taken < CHAIN and at < n and (length := step(at)):
            at, taken = at + length, taken + 1
        if taken == CHAIN or (taken and at == n):
            return cand
    return None


def dataflash_records(data: bytes) -> tuple[bytes, Damage]:
    """The whole records of a binary DataFlash log, and what was left out (module docstring)."""
    lengths = {FMT_TYPE: FMT_LENGTH}
    n = len(data)

    def step(ofs: int) -> int:
        if data[ofs : ofs + 2] != DATAFLASH_HEAD or ofs + 3 > n:
            return 0
        length = lengths.get(data[ofs + 2], 0)
        return length if length >= 3 and ofs + length <= n else 0

    def commit(ofs: int, length: int) -> None:
        if data[ofs + 2] == FMT_TYPE and length >= 5:
            lengths[data[ofs + 3]] = data[ofs + 4]

    def header(ofs: int) -> bool:
        if ofs + 3 > n:  # the file ends inside what may be a header: a cut record
            return DATAFLASH_HEAD.startswith(data[ofs:])
        return data[ofs : ofs + 2] == DATAFLASH_HEAD and data[ofs + 2] in lengths

    return _scan(data, 0, step, commit, header)


def ulog_records(data: bytes) -> tuple[bytes, Damage]:
    """The file header and whole messages of a ULog file, and what was left out."""
    n = len(data)
    formats: Formats = {}
    subscribed: dict[int, tuple[int, int] | None] = {}  # msg id -> its data's size bounds

    def step(ofs: int) -> int:
        if ofs + 3 > n:
            return 0
        size, kind = (int(v) for v in struct.unpack_from("<HB", data, ofs))
        end = ofs + 3 + size
        if kind not in ULOG_TYPES or end > n or (kind == ord("B") and ofs != ULOG_HEADER):
            return 0
        if kind == ord("D"):
            if size < 2:
                return 0
            msg_id = struct.unpack_from("<H", data, ofs + 3)[0]
            if msg_id not in subscribed:
                return 0
            bounds = subscribed[msg_id]
            if bounds is not None and not bounds[0] <= size - 2 <= bounds[1]:
                return 0
        if kind == ord("A") and (size < 4 or data[ofs + 6 : end].decode("ascii", "replace")
                                 not in formats):  # fmt: skip
            return 0
        if kind == ord("F") and b":" not in data[ofs + 3 : end]:
            return 0
        return 3 + size

    def commit(ofs: int, length: int) -> None:
        kind = data[ofs + 2]
        payload = data[ofs + 3 : ofs + length]
        if kind == ord("F"):
            name, _, spec = payload.decode("ascii", "replace").partition(":")
            formats[name] = [tuple(f.strip().split(" ", 1)) for f in spec.split(";") if f.strip()]
        elif kind == ord("A"):
            name = payload[3:].decode("ascii", "replace")
            subscribed[struct.unpack_from("<H", payload, 1)[0]] = _payload_bounds(name, formats)

    def header(ofs: int) -> bool:
        return ofs + 3 > n or data[ofs + 2] in ULOG_TYPES  # a short end: a cut header

    return _scan(data, min(ULOG_HEADER, n), step, commit, header)


Formats = dict[str, list[tuple[str, ...]]]
"""ULog format name -> its fields ``(type, name)``."""


def _payload_bounds(name: str, formats: Formats) -> tuple[int, int] | None:
    """Smallest and largest data bytes of format ``name``: PX4 leaves out trailing padding
    fields (``_padding...``), so a message may be shorter by those; None if unknown."""
    fields = formats.get(name)
    if fields is None:
        return None
    full = _format_size(name, formats, frozenset())
    if full is None:
        return None
    trailing = 0
    for entry in reversed(fields):
        if len(entry) < 2 or not entry[1].startswith("_padding"):
            break
        size = _format_size_of(entry[0], formats, frozenset({name}))
        if size is None:
            return None
        trailing += size
    return full - trailing, full


def _format_size(name: str, formats: Formats, seen: frozenset[str]) -> int | None:
    """Payload bytes of format ``name`` (nested formats included), or None if unknown."""
    fields = formats.get(name)
    if fields is None or name in seen:
        return None
    total = 0
    for entry in fields:
        size = _format_size_of(entry[0], formats, seen | {name})
        if size is None:
            return None
        total += size
    return total


def _format_size_of(ctype: str, formats: Formats, seen: frozenset[str]) -> int | None:
    """Bytes of one field type such as ``float[4]`` or a nested format's name."""
    match = re.fullmatch(r"([A-Za-z0-9_]+)(?:\[(\d+)\])?", ctype)
    if match is None:
        return None
    base, count = match.group(1), int(match.group(2) or 1)
    size = ULOG_SIZES.get(base)
    if size is None:
        size = _format_size(base, formats, seen)
    return None if size is None else size * count
