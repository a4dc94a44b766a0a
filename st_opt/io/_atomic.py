"""Atomic writes: write to a temporary file next to the target, then rename it.

An interrupted run therefore leaves either the old file or the new one, never
a truncated file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from ..exceptions import DataError

__all__ = ["atomic_write", "atomic_path"]


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", **open_kwargs):
    """Open a temporary file in ``path``'s folder; on success rename it to ``path``.

    Parameters
    ----------
    path : str or Path
    mode : {"w", "wb"}
    **open_kwargs
        Passed to :func:`open` (e.g. ``encoding``, ``newline``).

    Raises
    ------
    DataError
        If the folder does not exist or is not writable, or writing fails (a full disk, a file
        size limit...); the message names the path. The temporary file is removed in every case,
        the old file (if any) is left as it was.
    """
    if "b" not in mode:
        open_kwargs.setdefault("encoding", "utf-8")
    with atomic_path(path) as tmp, open(tmp, mode, **open_kwargs) as handle:
        yield handle


@contextlib.contextmanager
def atomic_path(path, suffix: str = ".tmp"):
    """A temporary file name in ``path``'s folder for a library that writes files by name; on success
    the file is synced and renamed to ``path``, on failure removed.

    ``suffix`` ends the temporary name (some writers insist on their extension, e.g. ``".c3d"``).

    Raises
    ------
    DataError
        If the folder does not exist or is not writable, or writing fails (an ``OSError`` such as
        a full disk); the message names the path.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise DataError(f"{path}: cannot write, the folder {folder} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=folder)
        os.close(fd)
    except OSError as exc:
        raise DataError(f"{path}: cannot write ({exc.strerror or exc})") from None
    try:
        yield tmp
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.chmod(tmp, _file_mode(path))
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):        # writes to a descriptor name no file: "No space left on device"
            raise DataError(f"{path}: cannot write ({exc.strerror or exc})") from exc
        raise


def _file_mode(path: Path) -> int:
    """The permissions the file would get from a plain ``open``: the old file's, else 0o666 less the umask."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


def read_npz_arrays(path, what: str) -> dict:
    """All arrays of an ``.npz`` file (no pickles), or a :class:`DataError` naming the file.

    A truncated or corrupt archive can fail in many ways (a bad zip directory, a bad CRC, a
    broken deflate stream, a malformed array header); each becomes one DataError.
    """
    import zipfile
    import zlib

    import numpy as np
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error, UnicodeDecodeError,
            NotImplementedError) as exc:
        raise DataError(f"{path}: cannot read the {what} ({type(exc).__name__}: {exc})") from None


def read_json(path, what: str):
    """The parsed content of a JSON file, or a :class:`DataError` naming the file."""
    import json
    from pathlib import Path
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DataError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON (truncated or corrupt?): {exc}") from None
