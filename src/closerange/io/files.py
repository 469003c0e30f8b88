"""Writing results so that a crash never leaves half a file, nor half a folder (DESIGN.md).

A file is written to a temporary name in its folder and renamed
(:func:`write_bytes_atomic`). A folder of result files is written whole into
a temporary folder beside it and swapped in by one rename
(:func:`replace_folder`), so that an interrupted run leaves the old folder
or the new one, never a mix. Every failure to write (read-only, a file where
a folder should be, the disk full) is an :class:`~closerange.exceptions.InputError`
naming the path and the reason; the temporary file or folder is removed.
"""
from __future__ import annotations

import csv
import ctypes
import errno
import io
import json
import os
import shutil
import tempfile
from pathlib import Path

from ..exceptions import InputError

__all__ = ["write_bytes_atomic", "write_text_atomic", "write_json_atomic", "csv_text", "replace_folder",
           "exchange_folders", "stale_siblings", "make_folder", "write_error"]


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_error(path, error, what="write"):
    """The :class:`InputError` for an ``OSError`` met writing ``path``: one sentence, path and reason."""
    reason = error.strerror or str(error)
    if error.errno == errno.ENOSPC:
        reason = "no space left on the device"
    return InputError(f"cannot {what} {path}: {reason}")


def write_bytes_atomic(path, data):
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename.

    Raises :class:`~closerange.exceptions.InputError` (path and reason) when it cannot be written; the
    temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent if str(path.parent) else ".")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a result file gets the usual permissions
        os.replace(tmp, path)
    except OSError as error:
        raise write_error(path, error) from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.remove(tmp)
    return path


def write_text_atomic(path, text):
    """Write ``text`` (UTF-8) atomically (see :func:`write_bytes_atomic`)."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path, data):
    """Write ``data`` as indented JSON (see :func:`write_text_atomic`)."""
    return write_text_atomic(path, json.dumps(data, indent=2) + "\n")


def csv_text(header, rows):
    """A CSV table (header line, then ``rows``) as text, ``\\n`` line ends."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return out.getvalue()


def make_folder(directory, what="folder"):
    """Create ``directory`` (and its parents) if needed; InputError naming the path and the reason, e.g. the
    file that stands where a folder of the path should be."""
    directory = Path(directory)
    for folder in (directory, *directory.parents):
        if folder.exists():
            if not folder.is_dir():
                raise InputError(f"cannot create the {what} {directory}: {folder} is a file, not a folder")
            break
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise write_error(directory, error, f"create the {what}") from None
    return directory


_RENAME_EXCHANGE = 2  # linux/fs.h


def exchange_folders(a, b):
    """Swap the folders ``a`` and ``b`` in one step (Linux ``renameat2(RENAME_EXCHANGE)``): True when swapped,
    False where the system or the file system cannot (then nothing changed); any other failure an ``OSError``
    naming ``b``. :func:`replace_folder` swaps its new folder in with it, else falls back to two renames."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    at_fdcwd = -100
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(b))


def stale_siblings(directory):
    """The temporary folders that interrupted runs of :func:`replace_folder` left beside ``directory``."""
    directory = Path(directory)
    parent = directory.parent if str(directory.parent) else Path(".")
    if not parent.is_dir():
        return []
    return sorted(p for p in parent.iterdir()
                  if p.name.startswith((f".{directory.name}.new-", f".{directory.name}.old-")) and p.is_dir())


def replace_folder(directory, files):
    """Replace the folder ``directory`` as a whole by the files ``{name: text}``; returns their paths.

    The files are written into a temporary folder beside ``directory``,
    which is then swapped in by one atomic exchange (Linux; elsewhere two
    renames, between which the old folder sits beside the target under a
    hidden name) and the old content removed. An interrupted run therefore
    leaves the old folder or the new one, never a mix; the temporary folders
    of earlier interrupted runs are removed first. The caller decides whether
    ``directory`` may be replaced (it must hold nothing else of value).

    Raises :class:`~closerange.exceptions.InputError` (path and reason) when
    the folder cannot be written; ``directory`` is then left as it was.
    """
    directory = Path(directory)
    parent = directory.parent if str(directory.parent) else Path(".")
    tmp = None
    try:
        make_folder(directory, "result folder")  # a new one empty: then always a swap
        for stale in stale_siblings(directory):
            shutil.rmtree(stale, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.new-", dir=parent))
        for name, text in files.items():
            with open(tmp / name, "wb") as f:
                f.write(text.encode("utf-8"))
            os.chmod(tmp / name, 0o666 & ~_umask())
        os.chmod(tmp, 0o777 & ~_umask())
        if exchange_folders(tmp, directory):
            shutil.rmtree(tmp, ignore_errors=True)  # now the old folder
            tmp = None
        else:
            old = Path(tempfile.mkdtemp(prefix=f".{directory.name}.old-", dir=parent))
            os.rename(directory, old / "folder")
            os.rename(tmp, directory)
            tmp = None
            shutil.rmtree(old, ignore_errors=True)
    except OSError as error:
        raise write_error(directory, error, "write the result folder") from None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return [directory / name for name in files]
