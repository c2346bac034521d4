"""Atomic file writes: a reader (or a crash, or Ctrl-C) never sees a half-written file.

Each helper writes to a temporary file in the destination's folder, flushes it to disk and
``os.replace``-s it over the destination, which is atomic on POSIX and Windows.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator


@contextlib.contextmanager
def _atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on error it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{suffix}", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with _atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, data: Any, indent: int = 2) -> None:
    """Write ``data`` as JSON (NaN/inf rejected, keys kept in order) to ``path`` atomically."""
    atomic_write_text(path, json.dumps(data, indent=indent, allow_nan=False) + "\n")


def atomic_write_with(path: str | Path, writer: Callable[[Path], Any], suffix: str = "") -> None:
    """Call ``writer(tmp_path)`` to produce the file, then move it over ``path`` atomically.

    ``suffix`` is kept at the end of the temporary name (``.zip``: SB3's ``save`` appends
    ``.zip`` to a path without it).
    """
    with _atomic_path(path, suffix) as tmp:
        writer(tmp)


def atomic_save_model(model: Any, path: str | Path) -> None:
    """``model.save(path)`` atomically (``path`` should end in ``.zip``)."""
    atomic_write_with(path, lambda tmp: model.save(tmp), suffix=".zip")


def atomic_save_replay_buffer(model: Any, path: str | Path) -> None:
    """``model.save_replay_buffer(path)`` atomically (``path`` should end in ``.pkl``)."""
    atomic_write_with(path, lambda tmp: model.save_replay_buffer(tmp), suffix=".pkl")


__all__ = ["atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_write_with",
           "atomic_save_model", "atomic_save_replay_buffer"]
