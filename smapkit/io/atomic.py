"""Atomic writes: a file or folder appears whole at its path or not at all.

Everything is written to a temporary path in the destination's own folder (so the final
rename never crosses a file system) and renamed into place only when the write succeeded;
on failure the temporary path is removed and whatever was at the destination stays.

The temporary name is ``.<name>.tmp-<pid>-<8 hex><suffix>``: hidden, unique per writer
(process and call), and ending in the destination's suffix, so writers that choose a format
from the extension (``np.save`` appends ``.npy`` otherwise; ``cv2.imwrite`` needs ``.png``)
write the right thing. :func:`remove_stale_temps` clears the ones a killed process left.

    atomic_write_bytes(path, data)            # bytes, fsynced
    atomic_write_text(path, text)             # UTF-8 text, fsynced
    with atomic_path(path) as tmp:            # anything that writes to a path
        torch.save(obj, tmp)                  # (np.save, cv2.imwrite, a whole folder, ...)
"""
from __future__ import annotations

import logging
import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "remove_stale_temps", "temp_path"]


def temp_path(path: str | Path) -> Path:
    """A fresh temporary path next to ``path``: ``.<name>.tmp-<pid>-<8 hex><suffix>``."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}{path.suffix}")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        try:
            path.unlink()
        except OSError:
            pass


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | Path, *, overwrite: bool = True, fsync: bool = False) -> Iterator[Path]:
    """Yield a temporary path (not created) next to ``path``; the body writes a file or a
    folder there, and on success it is renamed to ``path``. If the body raises, the temporary
    file or folder is removed and ``path`` is left as it was. The parent folder is created.

    ``overwrite``: an existing file at ``path`` is replaced and an existing folder removed
    first (True); or only an empty folder is replaced, anything else raises
    ``FileExistsError`` and the new one is discarded (False). ``fsync``: flush a written file
    to disk before the rename.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        yield tmp
        if fsync and tmp.is_file():
            _fsync_file(tmp)
        if tmp.is_dir():
            try:
                if path.is_dir() and not path.is_symlink():
                    if overwrite:
                        shutil.rmtree(path)
                    else:
                        path.rmdir()        # only an empty folder: OSError otherwise
                elif path.exists() and not overwrite:
                    raise FileExistsError(path)
                os.replace(tmp, path)
            except OSError as exc:
                if overwrite:
                    raise
                raise FileExistsError(f"{path} appeared while writing") from exc
        else:
            if not overwrite and path.exists():
                raise FileExistsError(f"{path} exists")
            os.replace(tmp, path)
    finally:
        _remove(tmp)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (fsynced before the rename)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (fsynced before the rename)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def remove_stale_temps(parent: str | Path, name: str) -> int:
    """Delete ``parent/.<name>.tmp-<pid>-*`` files and folders whose process is gone (a
    kill -9 leftover); those of running processes stay. Returns how many were removed."""
    removed = 0
    prefix = f".{name}.tmp-"
    for tmp in Path(parent).glob(f"{prefix}*"):
        try:
            pid = int(tmp.name[len(prefix):].split("-")[0])
            os.kill(pid, 0)                 # still running: leave it alone
            continue
        except (ValueError, ProcessLookupError):
            pass
        except PermissionError:
            continue
        _remove(tmp)
        removed += 1
    if removed:
        log.info("removed %d stale temporary path(s) of %s in %s", removed, name, parent)
    return removed
