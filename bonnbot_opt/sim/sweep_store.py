"""Where a sweep's rows go: a CSV file (a line per run) or a Parquet folder (a file per run), locked, resumable.

A row is written the moment its run finishes: CSV — one ``write`` of a complete line, then flush and fsync (a
partial last line left by a kill is cut off on resume); Parquet — one file per row, written to a temporary name
and renamed (:func:`bonnbot_opt.io.atomic_write`); corrupt parts are moved to ``_quarantine/`` and recomputed;
a finished sweep's parts are compacted into one ``compacted.parquet`` (:meth:`ParquetStore.compact`), which a
resumed or extended sweep reads like the parts. Provenance (:mod:`bonnbot_opt.provenance`): each Parquet part
and the compacted file in their schema metadata (key ``bonnbot-opt``), a CSV in ``<file>.provenance.json``.
One sweep at a time per output: an exclusive ``flock`` on it, a second sweep is refused in one line. The sweep
itself (grid, runs, executors) is :mod:`bonnbot_opt.sim.sweep`.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from bonnbot_opt import provenance as prov
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.io import atomic_write

log = logging.getLogger(__name__)

#: Parquet schema-metadata key of the provenance JSON (:mod:`bonnbot_opt.provenance`).
PROVENANCE_KEY = prov.KEY
_KEY = re.compile(r"^[0-9a-f]{16}$")
#: The file a finished Parquet sweep's parts are compacted into (not 16 hex digits: never taken for a part).
COMPACTED = "compacted.parquet"
_PART_TMP = re.compile(r"^\.[0-9a-f]{16}\.parquet\.[^/]+\.tmp$")  # bonnbot_opt.io.atomic_write's temporaries
QUARANTINE = "_quarantine"


def _locked_by_other(path: Path) -> InvalidInputError:
    return InvalidInputError("sweep.output", f"{path} is being written by another sweep (it holds the lock); "
                                             "wait for that one to finish or choose another output")


class _Locked:
    """An exclusive ``flock`` on an open file or folder; a second holder is refused at once (no waiting)."""

    def __init__(self, path: Path, fd: int) -> None:
        import fcntl

        self.path, self.fd = path, fd
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise _locked_by_other(path) from None

    def release(self) -> None:
        os.close(self.fd)  # closing the descriptor releases the lock


class CsvStore:
    """Rows appended to one CSV file; a complete line per row, flushed and fsynced.

    Only this store's own damage is repaired, never a user's content: a file whose header is not this sweep's
    columns is refused untouched; a last line without its newline is kept (a newline is added) when it parses
    into exactly one row of the header's width with a valid key — what an editor that strips the final newline
    leaves — and cut off otherwise (a write stopped by a kill; each row is one ``write`` of a whole line, so a
    torn row is short of fields), with a warning that gives the bytes.
    """

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path, self.columns = path, columns

    def lock(self) -> _Locked:
        """Hold the output exclusively (``flock`` on the file itself; created empty if missing)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        return _Locked(self.path, os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o666))

    def _parse(self, line: bytes) -> list[str] | None:
        try:
            rows = list(csv.reader(io.StringIO(line.decode("utf-8"), newline="")))
        except (UnicodeDecodeError, csv.Error):
            return None
        return rows[0] if len(rows) == 1 else None

    def existing_keys(self) -> set[str]:
        if not self.path.exists():
            return set()
        raw = self.path.read_bytes()
        if not raw:
            return set()
        first = raw.split(b"\n", 1)[0]
        if self._parse(first) != self.columns:
            raise InvalidInputError("sweep.output", f"{self.path} holds other columns than this sweep; "
                                    "use another output file")
        if not raw.endswith(b"\n"):
            cut = raw.rfind(b"\n") + 1
            last = self._parse(raw[cut:])
            if cut == 0 or (last is not None and len(last) == len(self.columns) and _KEY.match(last[0])):
                log.warning("%s: the last row lacks its newline; kept, newline added", self.path)
                with self.path.open("ab") as fh:
                    fh.write(b"\n")
                    fh.flush()
                    os.fsync(fh.fileno())
                raw += b"\n"
            else:
                log.warning("%s: cutting off an incomplete last line (%d bytes: %r) left by an interrupted run; "
                            "its run is done again", self.path, len(raw) - cut, raw[cut:cut + 60])
                with self.path.open("r+b") as fh:
                    fh.truncate(cut)
                    os.fsync(fh.fileno())
                raw = raw[:cut]
        reader = csv.reader(io.StringIO(raw.decode("utf-8")))
        next(reader, None)
        keys = [r[0] for r in reader if r]
        if len(keys) != len(set(keys)):
            raise InvalidInputError("sweep.output", f"{self.path} holds a key twice (edited by hand?)")
        return set(keys)

    def append(self, row: Mapping[str, Any]) -> None:
        new = not self.path.exists() or self.path.stat().st_size == 0
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        if new:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            w.writerow(self.columns)
        w.writerow([_cell(row.get(c)) for c in self.columns])
        with self.path.open("a", encoding="utf-8", newline="") as fh:
            fh.write(buf.getvalue())
            fh.flush()
            os.fsync(fh.fileno())


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, list | tuple):
        return json.dumps(list(v))
    if isinstance(v, float):
        return repr(v)
    return str(v)


class ParquetStore:
    """Rows as a Parquet dataset: a folder with one file ``<key>.parquet`` per row (atomic rename).

    Its own files are ``<16 hex digits>.parquet`` and, while being written, ``.<key>.parquet.*.tmp``;
    nothing else in the folder is read, moved or deleted. On resume, leftover temporaries of this store are
    removed, and a part that cannot be read whole with its page checksums (or has no ``key`` column, no row, or a
    key other than its name) is moved to ``_quarantine/`` (a name pyarrow's dataset discovery skips) with a
    warning, and its run is done again.
    """

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path, self.columns = path, columns

    def lock(self) -> _Locked:
        """Hold the output exclusively (``flock`` on the folder; created if missing)."""
        if self.path.exists() and not self.path.is_dir():
            raise InvalidInputError("sweep.output", f"{self.path} exists and is not a Parquet folder")
        self.path.mkdir(parents=True, exist_ok=True)
        return _Locked(self.path, os.open(self.path, os.O_RDONLY | os.O_DIRECTORY))

    def existing_keys(self) -> set[str]:
        import pyarrow.parquet as pq

        if not self.path.exists():
            return set()
        if not self.path.is_dir():
            raise InvalidInputError("sweep.output", f"{self.path} exists and is not a Parquet folder")
        for tmp in self.path.iterdir():
            if _PART_TMP.match(tmp.name):
                tmp.unlink()
        keys = set()
        compacted = self.path / COMPACTED
        if compacted.exists():
            try:
                keys.update(pq.read_table(compacted, page_checksum_verification=True).column("key").to_pylist())
            except Exception as exc:  # noqa: BLE001 - as for a part: quarantined, its runs done again
                dest = self._quarantine(compacted)
                log.warning("%s: unreadable (%s); moved to %s, its runs are done again", compacted,
                            " ".join(str(exc).split())[:120], dest)
        for part in sorted(self.path.glob("*.parquet")):
            if not _KEY.match(part.stem):
                continue  # not one of ours
            try:  # read whole (a part is one row), page checksums verified: the footer alone can be intact
                table = pq.read_table(part, page_checksum_verification=True)
                problem = ("it has no key column" if "key" not in table.schema.names else
                           "it holds no row" if table.num_rows < 1 else
                           "its key is not its name" if table.column("key").to_pylist() != [part.stem] else None)
            except Exception as exc:  # noqa: BLE001 - pyarrow raises ArrowInvalid, OSError, UnicodeDecodeError, ...
                problem = f"unreadable: {' '.join(str(exc).split())[:120]}"
            if problem is None:
                keys.add(part.stem)
                continue
            dest = self._quarantine(part)
            log.warning("%s: a corrupt part (%s); moved to %s, its run is done again", part, problem, dest)
        return keys

    def _quarantine(self, part: Path) -> Path:
        folder = self.path / QUARANTINE
        folder.mkdir(exist_ok=True)
        dest = folder / part.name
        k = 1
        while dest.exists():
            dest = folder / f"{part.name}.{k}"
            k += 1
        os.replace(part, dest)
        return dest

    def append(self, row: Mapping[str, Any], provenance: Mapping[str, Any] | None = None) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist([{c: row.get(c) for c in self.columns}])
        if provenance is not None:
            table = table.replace_schema_metadata({PROVENANCE_KEY: prov.to_json(provenance)})
        with atomic_write(self.path / f"{row['key']}.parquet") as fh:  # temporary .<key>.parquet.*.tmp
            pq.write_table(table, fh, write_page_checksum=True)

    def compact(self, provenance: Mapping[str, Any]) -> int:
        """Put every row (parts and an earlier compacted file) into :data:`COMPACTED` (atomic) with the sweep's
        ``provenance`` in its schema metadata and each row's own (its config and seed) in a ``provenance``
        column, then delete the parts. Resuming reads the compacted file's keys like the parts' (a kill between
        the rename and the deletions leaves rows in both; readers keep one per key). Returns the row count."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        parts = [p for p in sorted(self.path.glob("*.parquet")) if _KEY.match(p.stem)]
        if not parts:
            return 0
        tables = [_read_with_provenance(p) for p in parts]
        target = self.path / COMPACTED
        if target.exists():
            tables.insert(0, pq.read_table(target))
        table = pa.concat_tables(tables, promote_options="permissive")
        keep = _last_per_key(table.column("key").to_pylist())
        table = table.take(pa.array(keep, type=pa.int64()))
        table = table.replace_schema_metadata({PROVENANCE_KEY: prov.to_json(provenance)})
        with atomic_write(target) as fh:
            pq.write_table(table, fh, write_page_checksum=True)
        for p in parts:
            p.unlink()
        return int(table.num_rows)


def _read_with_provenance(part: Path) -> Any:
    """A part as a table with its row's provenance (schema metadata) as a ``provenance`` string column."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pq.read_table(part)
    meta = (t.schema.metadata or {}).get(PROVENANCE_KEY.encode())
    col = pa.array([meta.decode() if meta else None] * t.num_rows, type=pa.string())
    return t.replace_schema_metadata(None).append_column("provenance", col)


def _last_per_key(keys: Sequence[str]) -> list[int]:
    """Indices of the last occurrence of each key, in first-occurrence order."""
    last: dict[str, int] = {}
    for i, k in enumerate(keys):
        last[k] = i
    return sorted(last.values())


def store_for(path: Path, columns: list[str]) -> CsvStore | ParquetStore:
    return ParquetStore(path, columns) if path.suffix.lower() == ".parquet" else CsvStore(path, columns)


def read_rows(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every row of a sweep output (CSV: values as strings; Parquet: typed), sorted by key."""
    path = Path(path)
    if path.suffix.lower() == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        files = sorted(f for f in path.glob("*.parquet") if f.name == COMPACTED or _KEY.match(f.stem))
        if not files:
            return []
        table = pa.concat_tables([pq.read_table(f) for f in files], promote_options="permissive")
        rows = table.to_pylist()
        rows = [rows[i] for i in _last_per_key([r["key"] for r in rows])]
    else:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    return sorted(rows, key=lambda r: r["key"])
