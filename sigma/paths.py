"""Output files a command line names: checked before any work, so that a long run does not end
in an unwritable path, and written without following a symbolic link, every write checked (a
full disk or the file size limit is a one-line error naming the file, not a traceback or a
signal)."""

from __future__ import annotations

import errno
import os
import signal
import threading
from pathlib import Path

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)


def check_output_file(path: Path | None, option: str, folder_made_later: bool = False) -> None:
    """Refuse (ValueError naming `option`) an output that could not be written: a folder, a
    symbolic link (a link at an output path would have the output overwrite its target), or
    a file in a folder that does not exist (unless `folder_made_later`: the command makes
    it). None (the option not given) passes."""
    if path is None:
        return
    if path.is_symlink():
        raise ValueError(f"{option} {path}: is a symbolic link; outputs are not written "
                         f"through one (remove it, or name another file)")
    if path.is_dir():
        raise ValueError(f"{option} {path}: is a folder, expected a file name")
    if not folder_made_later and not path.parent.is_dir():
        raise ValueError(f"{option} {path}: folder {path.parent} does not exist")


def open_output(path: Path, option: str) -> int:
    """A file descriptor for writing the output `path` (created or truncated), opened without
    following a symbolic link (O_NOFOLLOW); ValueError naming `option` and the file where it
    cannot be opened."""
    try:
        return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | _NOFOLLOW, 0o666)
    except OSError as exc:
        raise ValueError(f"{option} {path}: cannot write it ({write_error_reason(exc)})") \
            from None


def write_output(path: Path, data: str | bytes, option: str) -> None:
    """Write `data` to the output `path` (`open_output`), every write checked: ValueError, in
    one line naming `option` and the file, where it cannot be written whole."""
    fd = open_output(path, option)
    view = memoryview(data.encode() if isinstance(data, str) else data)
    try:
        try:
            while view:
                view = view[os.write(fd, view):]
        finally:
            os.close(fd)
    except OSError as exc:
        raise ValueError(f"{option} {path}: cannot write it ({write_error_reason(exc)})") \
            from None


def write_error_reason(exc: OSError) -> str:
    """Why a write failed, in words (a symbolic link, the file size limit, a full disk)."""
    if exc.errno == errno.ELOOP:
        return "it is a symbolic link; outputs are not written through one"
    if exc.errno == errno.EFBIG:
        return "file too large: the file size limit (ulimit -f) is reached"
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "no space left on the device (or the quota is used up)"
    return exc.strerror or str(exc)


def writes_fail_not_kill() -> None:
    """Past the file size limit (`ulimit -f`) a write then fails with EFBIG, which the
    writer reports, instead of SIGXFSZ killing the process with nothing said (children
    started later inherit this too). A no-op off the main thread or without SIGXFSZ."""
    if hasattr(signal, "SIGXFSZ") and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
