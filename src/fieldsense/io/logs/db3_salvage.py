"""ROS 2 SQLite storage files (``.db3``) cut off or damaged: the rows SQLite can still read.

A rosbag2 SQLite file holds the tables ``topics`` (``id``, ``name``, ``type``,
``serialization_format``, ...), ``messages`` (``id`` numbered 1, 2, ... in recording order,
``topic_id``, ``timestamp`` in ns, ``data`` the CDR bytes) and, from storage version 8 on,
``message_definitions``. A file cut off (the card pulled while copying) or with a damaged
page makes SQLite fail when its B-tree reaches the missing or damaged page, and ``rosbags``
refuses the file. Its whole pages are read into memory (a cut last page is left out, so
that no row of it is half zeros) and opened by the standard library's ``sqlite3``
(nothing is written beside the file), and:

- the ``topics`` table must be readable, else the file is refused in one line (its schema
  is gone);
- ``messages`` is read in ``id`` order; where a read fails at the row after id ``a``, the
  next readable row is looked for by looking up the row after ``m`` (by id ``m + 1``, or
  else the next larger id; doubling ``m - a``, then bisecting),
  and the ids ``a + 1`` to ``b`` skipped are counted as lost records. SQLite gives no byte
  offset of a damaged page, so such a stretch is reported by ids, its bytes as not known;
- when no row after the damage reads, the rest is the cut-off tail: its bytes are those the
  file header declares (page count times page size) beyond its last whole page, its
  records ``max(id) - a`` when the largest id still reads (from rosbag2's index on
  ``timestamp``, which holds every id, or the table), else at least one.
- A row is taken when its id is larger than the last one's, its topic and time are
  integers and its data a blob; others are damage (a damaged page can read as zeros).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from fieldsense.errors import InputError
from fieldsense.io.logs.mcap_salvage import Connection
from fieldsense.io.logs.resync import Damage

MESSAGES = "SELECT id, topic_id, timestamp, data FROM messages WHERE id > ? ORDER BY id"
ROW = "SELECT id, topic_id, timestamp, data FROM messages WHERE id = ?"
BY_ONE = 64
"""Rows read by lookups after a failed scan before scanning again."""
Row = tuple[Any, ...]
FARTHEST = 1 << 62
"""The largest id distance probed when looking for a readable row (ids are int64)."""


class DbSalvage:
    """The topics and readable message rows of a rosbag2 SQLite file (module docstring).

    Raises
    ------
    InputError
        When the file's schema or its ``topics`` table cannot be read.
    """

    def __init__(self, path: Path) -> None:
        self.damage = Damage()
        self.connections: list[Connection] = []
        self._messages: list[tuple[int, int, bytes]] = []  # time ns, topic id, raw
        self._tail: str | None = None  # the cut-off end, if rows after the damage are lost
        self._tail_records = 0
        data = path.read_bytes()
        page = int.from_bytes(data[16:18], "big") if len(data) >= 100 else 0
        self.page = 65536 if page == 1 else page
        self.declared = int.from_bytes(data[28:32], "big") * self.page
        whole = len(data) - len(data) % self.page if self.page else len(data)
        con = sqlite3.connect(":memory:")
        try:
            try:
                con.deserialize(data[:whole])  # a cut page is left out whole
                con.execute("PRAGMA writable_schema = ON")  # a file shorter than declared
            except sqlite3.DatabaseError as exc:
                raise InputError(f"{path}: not a readable SQLite file ({exc})") from None
            self._topics(path, con)
            self._rows(con)
            self._tail_bytes(whole, len(data))
        finally:
            con.close()

    def _topics(self, path: Path, con: sqlite3.Connection) -> None:
        try:
            rows = con.execute(
                "SELECT id, name, type, serialization_format FROM topics ORDER BY id"
            ).fetchall()
        except sqlite3.DatabaseError as exc:
            raise InputError(
                f"{path}: a ROS 2 SQLite bag whose schema or topics table cannot be read ({exc})"
            ) from None
        definitions: dict[str, tuple[str, str]] = {}
        try:
            for kind, encoding, text in con.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            ):
                definitions[str(kind)] = (str(text), str(encoding))
        except sqlite3.DatabaseError:
            pass  # older storage, or damaged: the typestore's own definitions are used
        for key, name, kind, fmt in rows:
            if fmt != "cdr":
                continue
            text, encoding = definitions.get(kind, ("", "ros2msg"))
            self.connections.append(Connection(int(key), str(name), str(kind), text, encoding))

    def _rows(self, con: sqlite3.Connection) -> None:
        last = 0
        while True:
            last, failed = self._scan(con, last)
            if failed:
                last, state = self._one_by_one(con, last)
                if state is None:
                    return
                if state:
                    continue
                resume = _resume(con, last)
                if resume is None:
                    self._lost_tail(con, last)
                    return
                what = f"rows with ids {last + 1} to {resume} of table messages unreadable"
                self._lost(what + ", skipped", resume - last)
                last = resume
            else:
                return

    def _scan(self, con: sqlite3.Connection, last: int) -> tuple[int, bool]:
        """Rows after id ``last`` in id order until one fails: the last id read, and whether
        one failed (a scan can fail a row or two before the damage, reading ahead)."""
        try:
            for row in con.execute(MESSAGES, (last,)):
                if not _whole(row, last):
                    return last, True
                last = row[0]
                self._messages.append((row[2], row[1], row[3]))
        except sqlite3.DatabaseError:
            return last, True
        return last, False

    def _one_by_one(self, con: sqlite3.Connection, last: int) -> tuple[int, bool | None]:
        """Up to :data:`BY_ONE` rows after id ``last`` by lookups: the last id read, and
        True (all read), False (a row does not read) or None (no rows left)."""
        for _ in range(BY_ONE):
            row = _one(con, last)
            if row is None or row is False:
                return last, None if row is None else False
            last = row[0]
            self._messages.append((row[2], row[1], row[3]))
        return last, True

    def _lost_tail(self, con: sqlite3.Connection, last: int) -> None:
        top = None
        for query in (
            "SELECT max(id) FROM messages INDEXED BY timestamp_idx",  # rosbag2's own index
            "SELECT max(id) FROM messages",
        ):
            try:
                top = con.execute(query).fetchone()[0]
                break
            except sqlite3.DatabaseError:  # (sqlite3.OperationalError: no such index)
                continue
        lost = int(top) - last if top is not None and int(top) > last else 1
        bound = "" if top is not None else "at least one record; "
        self._tail = f"messages after id {last} unreadable ({bound}a cut-off or damaged end)"
        self._tail_records = lost

    def _tail_bytes(self, whole: int, size: int) -> None:
        """Report the cut-off end found by :meth:`_lost_tail`, with the bytes it lacks
        (``whole``: the bytes of the file's whole pages, of ``size``)."""
        what = self._tail
        if self.declared > whole:
            what = what or "a cut-off end"
            if whole < size:
                what += f" (a cut page at byte {whole}, {size - whole} bytes of it present)"
            self.damage.add(whole, self.declared - whole, what, self._tail_records)
        elif what is not None:
            self._lost(what, self._tail_records)

    def _lost(self, what: str, records: int) -> None:
        """Count ``records`` lost rows whose bytes are not known (SQLite gives no offsets)."""
        self.damage.records += records
        self.damage.where.append(f"{what} (bytes not known)")

    @property
    def topics(self) -> dict[str, Connection]:
        return {c.topic: c for c in self.connections}

    def messages(self, connections: list[Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        """Messages of ``connections`` in timestamp order (ties in id order)."""
        by_id = {c.id: c for c in connections}
        order = sorted(
            (m for m in enumerate(self._messages) if m[1][1] in by_id),
            key=lambda m: (m[1][0], m[0]),
        )
        for _, (t, topic, raw) in order:
            yield by_id[topic], t, raw


def _whole(row: tuple[object, ...], last: int) -> bool:
    """Whether a ``messages`` row read after id ``last`` is plausible: a larger id, integer
    topic and time, a blob (a damaged page can read as rows of zeros)."""
    key, topic, stamp, data = row
    return (
        isinstance(key, int) and key > last and isinstance(topic, int)
        and isinstance(stamp, int) and type(data) is bytes
    )  # fmt: skip


def _one(con: sqlite3.Connection, after: int) -> Row | Literal[False] | None:
    """The first row with an id above ``after``; None if there is none, False if it does
    not read."""
    try:  # by its id first: a seek past ``after`` can land on the damaged page before it
        row = con.execute(ROW, (after + 1,)).fetchone()
        if row is None:  # ids need not follow each other
            row = con.execute(MESSAGES + " LIMIT 1", (after,)).fetchone()
    except sqlite3.DatabaseError:
        return False
    if row is None:
        return None
    return row if _whole(row, after) else False


def _readable(con: sqlite3.Connection, after: int) -> bool:
    """Whether the first row with an id above ``after`` reads (or there is none)."""
    return _one(con, after) is not False


def _resume(con: sqlite3.Connection, last: int) -> int | None:
    """The id after which rows read again past a failure after ``last``; None when no row
    after the failure reads."""
    step = 1
    while not _readable(con, last + step):
        step *= 2
        if step > FARTHEST:
            return None
    lo, hi = last + step // 2 if step > 1 else last, last + step
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if _readable(con, mid) else (mid, hi)
    return hi if _one(con, hi) else None
