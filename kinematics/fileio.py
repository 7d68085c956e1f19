"""File helpers: atomic output (a reader never sees a half-written file) and a validating
numeric CSV reader."""

from __future__ import annotations

import contextlib
import csv
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from spfinger.kinematics.errors import InputError

__all__ = [
    "StagedOutputs",
    "Table",
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "is_real_number",
    "number_from_cell",
    "read_json",
    "read_table",
    "read_text",
    "read_yaml",
    "staged_outputs",
    "stream_target",
    "writable_check",
]


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO]:
    """Open a temporary file beside ``path``; rename it over ``path`` only on success.

    If the body raises (Ctrl-C included), the temporary file is removed, ``path`` is left
    untouched (absent if it did not exist before) and so are folders this call created.

    Raises
    ------
    InputError
        If ``path`` is an existing directory.
    """
    target = Path(path)
    _refuse_directory(target)
    stream = stream_target(target)
    encoding = None if "b" in mode else "utf-8"
    newline = None if "b" in mode else ""
    if stream is not None:
        # a FIFO, a terminal, /dev/stdout: written into, never replaced by a rename
        try:
            with open(stream, mode, encoding=encoding, newline=newline) as fh:
                yield fh
        except OSError as exc:
            raise InputError(f"cannot write: {exc.strerror or exc}",
                             source=str(stream)) from None
        return
    target = _resolved(target)
    with _parent_created(target):
        tmp = _temporary(target)
        try:
            with open(tmp, mode, encoding=encoding, newline=newline) as fh:
                yield fh
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, target)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise


def stream_target(path: str | os.PathLike[str]) -> Path | None:
    """``path`` itself when it is an existing special file (a FIFO, a character device such
    as a terminal or ``/dev/null``, a socket), or a link into ``/proc`` (``/dev/stdout``
    redirected to a file): an output is then written into it as a stream, never replaced
    by a temporary file's rename (as root, that would replace ``/dev/full`` itself). None
    for a plain file or a path that does not exist."""
    target = Path(path)
    try:
        st = os.stat(target)
    except OSError:
        return None
    import stat

    if not stat.S_ISREG(st.st_mode):
        return target
    # /dev/stdout redirected to a file resolves to that file: replacing it would leave the
    # shell's descriptor on the old one
    if target.is_symlink() and (os.path.realpath(target).startswith("/proc/")
                                or os.path.abspath(target).startswith(("/dev/", "/proc/"))):
        return target
    return None


def _resolved(target: Path) -> Path:
    """A symbolic link to a plain file is written through: the file it points at is
    replaced, the link stays."""
    return Path(os.path.realpath(target)) if target.is_symlink() else target


def _refuse_directory(target: Path) -> None:
    if target.is_dir():
        raise InputError("is a directory: give a file name for this output",
                         source=str(target))


@contextlib.contextmanager
def _parent_created(target: Path) -> Iterator[None]:
    """Create the missing folders above ``target``; remove them again if the body fails."""
    missing = None
    for parent in [target.parent, *target.parent.parents]:
        if parent.exists():
            if not parent.is_dir():
                raise InputError("is a file, so no output can go inside it",
                                 source=str(parent))
            break
        missing = parent
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output folder: {exc.strerror or exc}",
                         source=str(target.parent)) from None
    try:
        yield
    except BaseException:
        if missing is not None:
            shutil.rmtree(missing, ignore_errors=True)
        raise


def _temporary(target: Path, folder: bool = False) -> str:
    """A temporary file (closed, with the mode a plain ``open()`` would give it) or folder
    beside ``target``; an error names ``target``, not the temporary."""
    try:
        if folder:
            return tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp",
                                    dir=target.parent)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                                   dir=target.parent)
    except OSError as exc:
        raise InputError(f"cannot write here: {exc.strerror or exc}",
                         source=str(target)) from None
    os.close(fd)
    # mkstemp makes the file 0600; give it the mode a plain open() would have
    os.chmod(tmp, 0o666 & ~_umask())
    return tmp


class StagedOutputs:
    """Outputs of one command, built under temporary names and published together.

    ``file(path)`` and ``dir(path)`` return where to write now (a temporary name beside the
    target); :meth:`commit` renames them all into place. Until then a failure or Ctrl-C
    leaves nothing: :func:`staged_outputs` removes every temporary and every folder it
    created. An existing output directory gets the new files (same names replaced).
    """

    def __init__(self) -> None:
        self._items: list[tuple[Path, Path]] = []
        self._stack = contextlib.ExitStack()

    def file(self, path: str | os.PathLike[str]) -> Path:
        """A temporary path to write the file ``path`` to."""
        target = Path(path)
        _refuse_directory(target)
        stream = stream_target(target)
        if stream is not None:      # written into at once (see stream_target)
            return stream
        target = _resolved(target)
        self._stack.enter_context(_parent_created(target))
        tmp = Path(_temporary(target))
        self._items.append((tmp, target))
        return tmp

    def dir(self, path: str | os.PathLike[str]) -> Path:
        """A temporary directory to build the directory ``path`` in."""
        target = Path(path)
        if target.exists() and not target.is_dir():
            raise InputError("exists and is not a directory", source=str(target))
        self._stack.enter_context(_parent_created(target))
        tmp = Path(_temporary(target, folder=True))
        self._items.append((tmp, target))
        return tmp

    def commit(self) -> None:
        """Rename every staged output into place."""
        for tmp, target in self._items:
            if tmp.is_dir() and target.is_dir():
                for f in tmp.iterdir():
                    dest = target / f.name
                    if dest.is_dir():
                        shutil.rmtree(dest)
                    elif f.is_dir() and dest.exists():
                        dest.unlink()
                    os.replace(f, dest)
                tmp.rmdir()
            else:
                os.replace(tmp, target)
        self._items.clear()

    def _discard(self) -> None:
        for tmp, _ in self._items:
            if tmp.is_dir():
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    tmp.unlink()
        self._items.clear()


@contextlib.contextmanager
def staged_outputs() -> Iterator[StagedOutputs]:
    """A :class:`StagedOutputs` committed when the body succeeds and discarded otherwise.

    Examples
    --------
    >>> with staged_outputs() as out:          # doctest: +SKIP
    ...     save_params(params, out.file("cal.json"))
    ...     write_report(result, out.dir("report"))
    """
    staged = StagedOutputs()
    with staged._stack:
        try:
            yield staged
            staged.commit()
        except BaseException:
            staged._discard()
            raise


def writable_check(path: str | os.PathLike[str]) -> None:
    """Fail now, before any work, when the output ``path`` cannot be written: a file is
    created and removed in the nearest folder that exists (a read-only mount, a folder
    without write permission, a parent that is a file all show here).

    Raises
    ------
    InputError
        Naming the output and the reason.
    """
    target = Path(path)
    if stream_target(target) is not None:
        if not os.access(target, os.W_OK):
            raise InputError("cannot write here: permission denied", source=str(target))
        return
    target = _resolved(target)
    folder = target.parent
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir():
        raise InputError("is a file, so no output can go inside it", source=str(folder))
    try:
        fd, probe = tempfile.mkstemp(prefix=".spfinger-probe.", dir=folder)
    except OSError as exc:
        raise InputError(f"cannot write here: {exc.strerror or exc}",
                         source=str(target)) from None
    os.close(fd)
    os.unlink(probe)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_open(path, "w") as fh:
        fh.write(text)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)


class Table(dict):
    """Columns of a validated numeric CSV: name → float array of shape (n,).

    Attributes
    ----------
    source : str
        The file.
    lines : numpy.ndarray of int, shape (n,)
        The line of the file (as an editor numbers it; the header is line 1) of each data
        row, so that a later check can name the line of a bad value.
    delimiter : str
        The delimiter found in the header (``,``, ``;`` or a tab).
    """

    source: str
    lines: np.ndarray
    delimiter: str

    def line_of(self, index: int) -> int:
        """Editor line number of data row ``index`` (0-based)."""
        return int(self.lines[index])


_DELIMITERS = (",", ";", "\t")
_DELIMITER_NAMES = {",": "comma", ";": "semicolon", "\t": "tab"}


def read_text(path: str | os.PathLike[str]) -> str:
    """The UTF-8 text of ``path`` (a leading BOM dropped, CRLF and CR turned into LF).

    Raises
    ------
    InputError
        If the file cannot be read, or is not UTF-8 (naming the line of the first bad
        byte).
    """
    src = str(path)
    try:
        data = Path(path).read_bytes()
    except IsADirectoryError:
        raise InputError("is a directory, not a file", source=src) from None
    except OSError as exc:
        raise InputError(f"cannot read file: {exc.strerror or exc}", source=src) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError(f"not UTF-8 text (byte 0x{data[exc.start]:02x}); save the file as "
                         "UTF-8", source=src, line=line) from None
    if "\x00" in text:
        line = text[: text.index("\x00")].count("\n") + 1
        raise InputError("holds a NUL byte: not a text file", source=src, line=line)
    return text.replace("\r\n", "\n").replace("\r", "\n")


def read_json(path: str | os.PathLike[str]) -> Any:
    """The JSON document in ``path`` (UTF-8, BOM allowed).

    Raises
    ------
    InputError
        If the file cannot be read, is not UTF-8, or is not valid JSON (naming the line).
    """
    import json
    text = read_text(path)

    def no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in pairs:
            if key in out:
                raise InputError("duplicate key: each key once (which of the values was "
                                 "meant?)", source=str(path),
                                 line=_line_of_second(text, json.dumps(key)), column=key)
            out[key] = value
        return out

    try:
        return json.loads(text, object_pairs_hook=no_duplicates)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON: {exc.msg} (column {exc.colno})", source=str(path),
                         line=exc.lineno) from None
    except RecursionError:
        raise InputError("not valid JSON: nested too deeply", source=str(path)) from None


def _line_of_second(text: str, quoted: str) -> int | None:
    """The line of the second occurrence of ``quoted`` followed by a colon (the duplicate
    key), None if it cannot be told."""
    import re

    hits = [m.start() for m in re.finditer(re.escape(quoted) + r"\s*:", text)]
    return text[: hits[1]].count("\n") + 1 if len(hits) > 1 else None


def read_yaml(path: str | os.PathLike[str]) -> Any:
    """The YAML document in ``path`` (safe loading), refusing a key given twice in one
    mapping (PyYAML would keep the last silently).

    Raises
    ------
    InputError
        Unreadable, not YAML (naming the line), or a duplicate key (naming key and line).
    """
    import yaml

    class _Strict(yaml.SafeLoader):
        pass

    def mapping(loader: Any, node: Any, deep: bool = False) -> dict[Any, Any]:
        out: dict[Any, Any] = {}
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node, deep=True)
            if key in out:
                raise InputError("duplicate key: each key once (which of the values was "
                                 "meant?)", source=str(path),
                                 line=key_node.start_mark.line + 1, column=str(key))
            out[key] = loader.construct_object(value_node, deep=True)
        return out

    _Strict.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    text = read_text(path)
    try:
        return yaml.load(text, Loader=_Strict)  # a SafeLoader subclass: safe
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise InputError(f"not valid YAML: {getattr(exc, 'problem', None) or exc}",
                         source=str(path),
                         line=None if mark is None else mark.line + 1) from None


def _choose_delimiter(header: str, required: tuple[str, ...]) -> str:
    """The delimiter that splits the header into the most required names (comma on ties)."""
    def score(d: str) -> tuple[int, int]:
        names = [h.strip() for h in header.split(d)]
        return (sum(c in names for c in required), len(names))
    return max(_DELIMITERS, key=score)


def read_table(path: str | os.PathLike[str], required: tuple[str, ...],
               optional: tuple[str, ...] = (), *, allow_extra_columns: bool = True) -> Table:
    """Read a numeric CSV with a header row; validate every cell.

    The one CSV reader of spfinger (the csv module; no pandas, whose import alone costs
    more than a small calibration). It accepts what spreadsheets and
    trackers write: a UTF-8 BOM (Excel's "CSV UTF-8"), CRLF line ends, and comma,
    semicolon or tab delimiters (found from the header); with semicolons or tabs a decimal
    comma (``1,25``) is read as a decimal point. Blank lines are skipped.

    Parameters
    ----------
    path : file path
    required : column names that must be present
    optional : column names read when present
    allow_extra_columns : bool
        Whether columns other than ``required`` and ``optional`` may be present (they are
        ignored); False makes an unknown column an error.

    Returns
    -------
    Table
        The required and present optional columns as float arrays, shape (n,), with the
        editor line number of each row.

    Raises
    ------
    InputError
        Naming file, line (editor numbering, header = line 1), column and value for a
        missing column, an empty file, a row with too few or too many values, an empty,
        non-numeric or non-finite cell, or a file that is not UTF-8 text.
    """
    src = str(path)
    text = read_text(path)
    lines = text.split("\n")
    first = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if first is None:
        raise InputError("file is empty (no header row)", source=src)
    header_line = first + 1
    delim = _choose_delimiter(lines[first], required)
    names = [h.strip().strip('"') for h in lines[first].split(delim)]
    for col in required:
        if col not in names:
            hint = ""
            for d in _DELIMITERS:
                if d != delim and col in [h.strip() for h in lines[first].split(d)]:
                    hint = f" (delimiter looks like {_DELIMITER_NAMES[d]})"
            raise InputError(f"missing column (header has {names}){hint}", source=src,
                             line=header_line, column=col)
    dup = sorted({n for n in names if names.count(n) > 1 and n})
    if dup:
        raise InputError("column appears more than once in the header", source=src,
                         line=header_line, column=dup[0])
    if not allow_extra_columns:
        unknown = [n for n in names if n not in (*required, *optional)]
        if unknown:
            raise InputError(f"unknown column (expected {[*required, *optional]})",
                             source=src, line=header_line, column=unknown[0])
    # The rows are split here, once, line by line, so that a row of the wrong length is
    # named by its editor line; each cell is then converted on its own, so that a bad one
    # is named by line, column and value.
    body = lines[first + 1:]
    keep = [i for i, ln in enumerate(body) if ln.strip()]
    if not keep:
        raise InputError("file has a header but no data rows", source=src)
    try:
        rows = [next(csv.reader([body[i]], delimiter=delim, quotechar='"',
                                skipinitialspace=True)) for i in keep]
    except csv.Error as exc:
        raise InputError(f"not valid CSV: {exc}", source=src) from None
    for i, row in zip(keep, rows, strict=True):
        if len(row) != len(names):
            what = "too few" if len(row) < len(names) else "too many"
            raise InputError(f"row has {what} values ({len(row)}, the header has "
                             f"{len(names)})", source=src, line=header_line + 1 + i)
    line_no = np.asarray([header_line + 1 + i for i in keep], dtype=int)
    out = Table()
    out.source, out.lines, out.delimiter = src, line_no, delim
    for col in (*required, *optional):
        if col not in names:
            continue
        j = names.index(col)
        values = np.empty(len(rows))
        for k, row in enumerate(rows):
            cell = row[j]
            try:
                values[k] = number_from_cell(cell, decimal_comma=delim != ",")
            except ValueError as exc:
                raise InputError(str(exc), source=src, line=int(line_no[k]), column=col,
                                 value=cell) from None
        out[col] = values
    return out


def is_real_number(value: Any) -> bool:
    """Whether a parsed JSON/YAML value is a finite number (an int or float, not a bool,
    not a string): the test every numeric entry of spfinger's files passes."""
    return isinstance(value, int | float) and not isinstance(value, bool) \
        and math.isfinite(value)


def number_from_cell(cell: str, *, decimal_comma: bool = False) -> float:
    """One cell as a finite float; ValueError naming what is wrong with it.

    Plain ``float`` with the spellings it accepts beyond a CSV number refused: digit
    underscores (``1_000``), and ``nan``/``inf`` as "must be finite".
    """
    text = cell.strip()
    if not text:
        raise ValueError("empty cell")
    if decimal_comma:
        text = text.replace(",", ".")
    if "_" in text:
        raise ValueError("not a number")
    try:
        value = float(text)
    except ValueError:
        raise ValueError("not a number") from None
    if not math.isfinite(value):
        raise ValueError("must be finite")
    return value

