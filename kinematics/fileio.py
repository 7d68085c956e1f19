"""File helpers: atomic output (a reader never sees a half-written file) and a validating
numeric CSV reader."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

__all__ = ["atomic_open", "atomic_write_bytes", "atomic_write_text", "read_table"]


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO]:
    """Open a temporary file beside ``path``; rename it over ``path`` only on success.

    If the body raises, the temporary file is removed and ``path`` is left untouched
    (absent if it did not exist before).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        # mkstemp makes the file 0600; give it the mode a plain open() would have
        os.chmod(tmp, 0o666 & ~_umask())
        encoding = None if "b" in mode else "utf-8"
        newline = None if "b" in mode else ""
        with os.fdopen(fd, mode, encoding=encoding, newline=newline) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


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


def read_table(path: str | os.PathLike[str], required: tuple[str, ...],
               optional: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read a numeric CSV with a header row; validate every cell.

    Parameters
    ----------
    path : file path
    required : column names that must be present
    optional : column names read when present

    Returns
    -------
    dict of column name to float array, shape (n,)
        Only the required and present optional columns. Extra columns are ignored.

    Raises
    ------
    InputError
        Naming file, row (1-based, header excluded), column and value for a missing
        column, an empty file, a non-numeric or non-finite cell, or a short row.
    """
    import csv

    from spfinger.kinematics.errors import InputError

    src = str(path)
    try:
        fh = open(path, newline="", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read file: {exc.strerror}", source=src) from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise InputError("file is empty (no header row)", source=src) from None
        except csv.Error as exc:
            raise InputError(f"not valid CSV: {exc}", source=src) from None
        names = [h.strip() for h in header]
        for col in required:
            if col not in names:
                raise InputError(f"missing column (header has {names})", source=src,
                                 column=col)
        wanted = [c for c in (*required, *optional) if c in names]
        index = {c: names.index(c) for c in wanted}
        cols: dict[str, list[float]] = {c: [] for c in wanted}
        try:
            for row_no, row in enumerate(reader, start=1):
                if not row or all(not cell.strip() for cell in row):
                    continue
                for c, j in index.items():
                    if j >= len(row):
                        raise InputError("row is too short", source=src, row=row_no,
                                         column=c)
                    cell = row[j].strip()
                    try:
                        val = float(cell)
                    except ValueError:
                        raise InputError("not a number", source=src, row=row_no, column=c,
                                         value=cell) from None
                    if not np.isfinite(val):
                        raise InputError("must be finite", source=src, row=row_no, column=c,
                                         value=cell)
                    cols[c].append(val)
        except csv.Error as exc:
            raise InputError(f"not valid CSV: {exc}", source=src) from None
    if required and not cols[required[0]]:
        raise InputError("file has a header but no data rows", source=src)
    return {c: np.asarray(v, dtype=float) for c, v in cols.items()}
