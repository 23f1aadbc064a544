"""Write files so that a crash, a Ctrl-C or a SIGKILL never leaves a half-written one behind.

Temporary files and folders are named `.<name>.<pid>.tmp` beside their final place; one left
by a killed process is removed by `remove_stale_tmp` when the next run starts.

Every rename and delete that kill-safety depends on goes through `replace`, `unlink` and
`remove_tree` here, which call `before_file_op` first when it is set: tests set it to SIGKILL
the process at a chosen operation (tests/test_faults_train.py).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

_TMP_NAME = re.compile(r"^\.(.+)\.(\d+)\.tmp$")

# Called with (operation, path) before every rename / delete below; None in normal use.
before_file_op: Callable[[str, Path], None] | None = None


def announce(operation: str, path: str | os.PathLike) -> None:
    """A point a kill may hit (`before_file_op`); the operations below announce themselves."""
    if before_file_op is not None:
        before_file_op(operation, Path(path))


def replace(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """os.replace (atomic on one file system)."""
    announce("replace", src)
    os.replace(src, dst)


def unlink(path: str | os.PathLike) -> None:
    announce("unlink", path)
    Path(path).unlink(missing_ok=True)


def remove_tree(path: str | os.PathLike) -> None:
    """Remove a folder (or a file) and everything in it; nothing when it does not exist."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return
    announce("remove_tree", path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def tmp_owner(path: str | os.PathLike) -> tuple[str, int] | None:
    """(final name, pid) of a `.<name>.<pid>.tmp` path, else None."""
    match = _TMP_NAME.match(Path(path).name)
    return (match.group(1), int(match.group(2))) if match else None


def tmp_path_for(path: str | os.PathLike) -> Path:
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def fsync_dir(directory: str | os.PathLike) -> None:
    """Make a rename or a new entry in `directory` durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def fsync_tree(directory: str | os.PathLike) -> None:
    """fsync every file under `directory`, then the folders (before renaming it into place)."""
    for root, _, files in os.walk(directory):
        for name in files:
            with open(os.path.join(root, name), "rb") as f:
                os.fsync(f.fileno())
        fsync_dir(root)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it replaces `path` in one rename.

    On any exception the temporary file is removed and `path` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_for(path)
    try:
        yield tmp
        with open(tmp, "rb") as f:  # make the bytes durable before the rename publishes them
            os.fsync(f.fileno())
        replace(tmp, path)
        fsync_dir(path.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_tmp(directory: str | os.PathLike, keep: Callable[[Path], bool] | None = None) -> list[Path]:
    """Remove the `.<name>.<pid>.tmp` files and folders directly in `directory` whose process is
    gone (a kill mid-write), except those `keep` says to keep (e.g. a finished checkpoint whose
    publication a kill interrupted); returns what was removed."""
    directory, removed = Path(directory), []
    if not directory.is_dir():
        return removed
    for entry in sorted(directory.iterdir()):
        owner = tmp_owner(entry)
        if owner and not alive(owner[1]) and not (keep is not None and keep(entry)):
            remove_tree(entry)
            removed.append(entry)
    return removed


def unwritable_reason(path: str | os.PathLike) -> str | None:
    """Why `path` (a file or folder to create or replace) cannot be written, or None if it can:
    checked on its nearest existing folder before any long work starts."""
    path = Path(path).absolute()
    existing = path if path.is_dir() else path.parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"{existing} is not a folder"
    if os.access(existing, os.W_OK | os.X_OK):
        return None
    try:  # access() does not say why; statvfs tells a read-only mount from missing permission
        read_only = bool(os.statvfs(existing).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    why = "on a read-only file system" if read_only else "not writable (permission denied)"
    return f"{existing} is {why}"


def refuse_existing(
    path: str | os.PathLike, overwrite: bool, error: type[Exception], alternative: str = ""
) -> None:
    """Earlier output is replaced only when asked: unless `overwrite`, an existing `path` raises
    `error` with the one wording every command uses (call it before any long work starts)."""
    if not overwrite and Path(path).exists():
        raise error(
            f"{path} already exists; pass --overwrite to replace it"
            + (f", or {alternative}" if alternative else "")
        )
