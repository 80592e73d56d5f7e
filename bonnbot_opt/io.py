"""Reading input files and writing outputs: one place for atomic writes, strict JSON and CSV (DESIGN §3).

Every file this project writes goes through :func:`atomic_write` (directly or via the text, JSON, CSV and
figure helpers below): the data are written to a temporary file in the target's folder, flushed, fsynced
and renamed over the target with :func:`os.replace`. A crash, a kill or an exception therefore leaves
either the old file or the new one, never a mix, and the temporary file is removed on any error.

Modes: a new file gets ``0o666`` minus the process umask (what ``open(path, "w")`` would give; ``mkstemp``
alone would give ``0o600``); a file that already exists keeps its mode.

JSON output is strict (RFC 8259): ``NaN`` and ``±Infinity`` are not JSON, so :func:`to_json_text` writes
them as ``null`` — decided because every reader (``jq``, browsers, pandas) takes ``null`` as "no value",
while a string such as ``"inf"`` would change a number column's type. Documents that must tell infinity
apart say so in a field of their own (e.g. the verifier's ``ok``).

Input: :func:`read_text` names the file when it is missing, a folder or not UTF-8; :func:`parse_json` refuses
integers of more than :data:`~bonnbot_opt.validation.MAX_INT_DIGITS` digits (they become a value that every
number check rejects, so the error names the field) and documents nested more than
:data:`~bonnbot_opt.validation.MAX_NESTING` levels.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import stat
import sys
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.validation import MAX_INT_DIGITS, MAX_NESTING, OversizedInt, check_nesting

PathLike = str | os.PathLike[str]


# --------------------------------------------------------------------------- writing
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _target_mode(path: Path) -> int:
    """The mode the written file gets: the existing file's, else ``0o666 & ~umask``."""
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except FileNotFoundError:
        return 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_write(path: PathLike) -> Iterator[BinaryIO]:
    """A binary file object whose contents replace ``path`` atomically when the block ends without error.

    The parent folder is created. On an exception the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = _target_mode(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fchmod(fh.fileno(), mode)
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes_atomic(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_write`)."""
    with atomic_write(path) as fh:
        fh.write(data)
    return Path(path)


def write_text_atomic(path: PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8 unless told; newlines written as given)."""
    return write_bytes_atomic(path, text.encode(encoding))


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every non-finite float (NaN, ±inf) replaced by ``None`` (lists, tuples, dicts walked)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "shape", None) == ():  # numpy scalar
        return finite_or_none(obj.item())
    return obj


def to_json_text(obj: Any, *, indent: int | None = 2, sort_keys: bool = False) -> str:
    """Strict JSON text of ``obj`` ending in a newline: non-finite floats become ``null`` (module docstring)."""
    return json.dumps(finite_or_none(obj), indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n"


def write_json_atomic(path: PathLike, obj: Any, *, indent: int | None = 2) -> Path:
    """Write ``obj`` as strict JSON (:func:`to_json_text`) to ``path`` atomically."""
    return write_text_atomic(path, to_json_text(obj, indent=indent))


def csv_cell(v: Any) -> Any:
    """A CSV cell: ``None`` → empty, lists → JSON text, floats as ``repr`` (round-trips exactly)."""
    if v is None:
        return ""
    if isinstance(v, list | tuple):
        return json.dumps(finite_or_none(list(v)), allow_nan=False)
    if isinstance(v, float):  # numpy floats too (their own repr would be "np.float64(...)")
        return repr(float(v))
    return v


def csv_text(rows: Iterable[Sequence[Any]], header: Sequence[str] | None = None, lineterminator: str = "\n") -> str:
    """CSV text of ``rows`` (each a sequence of cells, see :func:`csv_cell`) under ``header``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator=lineterminator)
    if header is not None:
        w.writerow(list(header))
    for r in rows:
        w.writerow([csv_cell(v) for v in r])
    return buf.getvalue()


def write_csv_atomic(path: PathLike, rows: Iterable[Sequence[Any]], header: Sequence[str] | None = None,
                     lineterminator: str = "\n") -> Path:
    """Write rows as CSV to ``path`` atomically."""
    return write_text_atomic(path, csv_text(rows, header, lineterminator))


def write_dict_rows_atomic(path: PathLike, rows: Sequence[Mapping[str, Any]],
                           columns: Sequence[str] | None = None) -> Path:
    """Write dict rows as CSV (columns: ``columns``, else every key in order of first appearance)."""
    cols = list(columns or [])
    if not cols:
        for r in rows:
            cols += [k for k in r if k not in cols]
    return write_csv_atomic(path, ([r.get(c) for c in cols] for r in rows), cols)


def savefig_atomic(fig: Any, path: PathLike, **kwargs: Any) -> Path:
    """``fig.savefig`` to ``path`` atomically; the format comes from the suffix (``.png`` if it has none)."""
    path = Path(path)
    fmt = kwargs.pop("format", None) or (path.suffix[1:].lower() or "png")
    with atomic_write(path) as fh:
        fig.savefig(fh, format=fmt, **kwargs)
    return path


# --------------------------------------------------------------------------- reading
def read_text(path: PathLike, what: str = "file") -> str:
    """The UTF-8 text of ``path`` (``-``: stdin); missing, a folder, unreadable or not UTF-8 → one-line error."""
    try:
        if str(path) == "-":
            stream = getattr(sys.stdin, "buffer", None)  # a replaced sys.stdin (tests) may be text only
            if stream is None:
                return sys.stdin.read()
            data = bytes(stream.read())
            path = "<stdin>"
        else:
            data = Path(path).read_bytes()
    except FileNotFoundError:
        raise InvalidInputError(what, f"file not found: {path}") from None
    except IsADirectoryError:
        raise InvalidInputError(what, f"is a directory: {path}") from None
    except PermissionError:
        raise InvalidInputError(what, f"permission denied: {path}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidInputError(
            what, f"{path} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})") from None


def _parse_int(text: str) -> int | OversizedInt:
    digits = len(text.lstrip("-"))
    return OversizedInt(digits) if digits > MAX_INT_DIGITS else int(text)


def parse_json(text: str, what: str = "file") -> Any:
    """Parsed JSON; a syntax error, a nesting deeper than :data:`MAX_NESTING` → one-line ``InvalidInputError``.

    Integers longer than :data:`MAX_INT_DIGITS` digits parse to an :class:`OversizedInt`, which every number
    check rejects naming its field.
    """
    try:
        data = json.loads(text, parse_int=_parse_int)
    except json.JSONDecodeError as exc:
        raise InvalidInputError(what, f"not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    except RecursionError:
        raise InvalidInputError(what, f"must nest at most {MAX_NESTING} levels deep") from None
    check_nesting(data, what)
    return data


def read_json(path: PathLike, what: str = "file") -> Any:
    """Read and parse the JSON file ``path`` (``-``: stdin), see :func:`read_text` and :func:`parse_json`."""
    return parse_json(read_text(path, what), what)


def parse_toml(text: str, what: str = "config") -> dict[str, Any]:
    """Parsed TOML; syntax errors and nesting deeper than :data:`MAX_NESTING` → one-line ``InvalidInputError``."""
    import tomllib

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError(what, f"not valid TOML ({exc})") from None
    except RecursionError:
        raise InvalidInputError(what, f"must nest at most {MAX_NESTING} levels deep") from None
    except ValueError:  # tomllib's int() of a literal over Python's 4300-digit limit
        raise InvalidInputError(what, f"holds an integer literal of over 4300 digits (at most {MAX_INT_DIGITS} "
                                      "are read)") from None
    check_nesting(data, what)
    return data


def read_toml(path: PathLike, what: str = "config") -> dict[str, Any]:
    """Read and parse the TOML file ``path``; errors name the file."""
    text = read_text(path, what)
    try:
        return parse_toml(text, what)
    except InvalidInputError as exc:
        raise InvalidInputError(what, f"{path}: {exc.rule}") from None
