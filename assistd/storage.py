"""Writes into a running session that fail loudly, and the free space they need.

No motion happens without its decision on disk, so a write that fails (ENOSPC, EIO, EROFS or
any other ``OSError``; an image OpenCV could not write, which it only says by returning False)
becomes a :class:`~assistd.errors.StorageError` naming the file, which stops the daemon.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy.typing as npt

from assistd.errors import StorageError
from assistd.logs import get_logger, scrub

log = get_logger("assistd.storage")


def describe(exc: OSError, path: Path) -> str:
    """``/path/file: [ENOSPC] No space left on device``: the file named, or the folder."""
    name = errno.errorcode.get(exc.errno or 0, "error")
    return f"{exc.filename or path}: [{name}] {exc.strerror or exc}"


@contextlib.contextmanager
def recording(path: Path) -> Iterator[None]:
    """Turn any ``OSError`` of the writes in the block into a :class:`StorageError`."""
    try:
        yield
    except OSError as exc:
        raise StorageError(f"cannot record the session: {describe(exc, path)}") from exc


def write_json(path: Path, data: Any, *, fsync: bool = False, **dumps: Any) -> None:
    """Replace ``path`` atomically with ``data`` as indented JSON, scrubbed of secrets (records
    hold model and remote text; the scrub of the text also covers what ``default=`` renders).
    ``fsync`` for a file a reader must find whole after a crash; ``dumps``: ``json.dumps``'s."""
    text = scrub(json.dumps(data, indent=2, **dumps)) + "\n"
    replace_atomically(path, text.encode("utf-8"), fsync=fsync)


def replace_atomically(path: Path, data: bytes, *, fsync: bool = False) -> None:
    """Write ``data`` beside ``path`` and rename it over ``path``: readers see the old file or
    the new one, never part of it. ``OSError`` propagates (see :func:`recording`)."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with tmp.open("wb") as fh:
            fh.write(data)
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def write_image(path: Path, image: npt.NDArray[Any], params: Sequence[int] = ()) -> None:
    """``cv2.imwrite`` that raises instead of returning False (libpng's "Write Error")."""
    if not cv2.imwrite(str(path), image, list(params)):
        free = shutil.disk_usage(path.parent).free if path.parent.is_dir() else 0
        raise StorageError(
            f"cannot record the session: {path}: image not written ({free // 1024} KiB free)"
        )


def free_mb(path: Path) -> float:
    """Free megabytes for an unprivileged writer on the filesystem of ``path``."""
    stat = os.statvfs(path)
    return stat.f_bavail * stat.f_frsize / 1e6


def check_free(path: Path, min_free_mb: float) -> float:
    """Refuse below ``min_free_mb`` (StorageError); warn below twice that. The free MB of the
    filesystem ``path`` is (or will be, when it does not exist yet) on."""
    existing = next((p for p in (path, *path.parents) if p.exists()), path)
    try:
        free = free_mb(existing)
    except OSError as exc:
        raise StorageError(f"cannot record the session: {describe(exc, path)}") from exc
    if free < min_free_mb:
        raise StorageError(
            f"cannot record the session: {path}: {free:.1f} MB free, below "
            f"session.min_free_mb ({min_free_mb:g} MB)"
        )
    if free < 2 * min_free_mb:
        log.warning("session storage is low", path=str(path), free_mb=round(free, 1))
    return free
