"""Atomic file writes: a reader (or a crash, or Ctrl-C) never sees a half-written file.

Each helper writes to a temporary file in the destination's folder, flushes it to disk and
``os.replace``-s it over the destination, which is atomic on POSIX and Windows.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np


def process_exists(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (signal 0; one owned by another user counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def current_umask() -> int:
    """The process's umask (Linux: read from ``/proc``; elsewhere set and restored at once)."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def _atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on error it is removed.

    The file gets the mode ``open()`` would give a new file (``0o666`` less the umask: 0644 under
    umask 022), not ``mkstemp``'s private 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{suffix}", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp_path, 0o666 & ~current_umask())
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


COMPACT_BUFFER_FORMAT = "sb3_cacc-compact-replay-buffer-1"
"""Marks a replay buffer saved by :func:`atomic_save_replay_buffer` (filled rows, gzip)."""


def atomic_save_replay_buffer(model: Any, path: str | Path, start: int = 0) -> int:
    """Save ``model.replay_buffer`` to ``path`` atomically: only its filled rows, gzip-compressed;
    returns the rows written up to (the buffer's ``pos``, or its size when full).

    SB3's ``save_replay_buffer`` pickles the whole preallocated buffer (173 MB for a 3-vehicle
    run of 3,000 steps); here every array whose first axis is the buffer's capacity is cut to
    the rows written so far, and :func:`load_replay_buffer` pads it back. With ``start > 0`` the
    file is a *chunk*: rows ``start`` … ``pos`` only, for a buffer that is not full and whose rows
    before ``start`` are in earlier files (a checkpoint chain, :func:`load_replay_buffer`); a
    1M-row buffer then costs each checkpoint its new rows, not all of them again.
    """
    buffer = model.replay_buffer
    rows = buffer.buffer_size if buffer.full else buffer.pos
    if start and (buffer.full or not 0 < start <= rows):
        raise ValueError(f"a replay buffer chunk from row {start} needs a buffer that is not full and holds "
                         f"more rows (pos {buffer.pos}, full {buffer.full})")
    state = dict(buffer.__dict__)
    cut = [k for k, v in state.items() if isinstance(v, np.ndarray) and v.ndim and len(v) == buffer.buffer_size]
    for key in cut:
        state[key] = state[key][start:rows]  # a view: pickle writes only these rows
    payload = {"format": COMPACT_BUFFER_FORMAT, "class": type(buffer), "rows": rows, "start": start, "cut": cut,
               "state": state}

    def write(tmp: Path) -> None:
        with gzip.open(tmp, "wb", compresslevel=1) as f:  # level 1: most of the gain, a fraction of the time
            pickle.dump(payload, f, protocol=pickle.HIGHEST_PROTOCOL)

    atomic_write_with(path, write, suffix=".pkl")
    return rows


def load_replay_buffer(model: Any, path: str | Path | Sequence[str | Path]) -> None:
    """Load a replay buffer into ``model``: the compact format of :func:`atomic_save_replay_buffer`
    (one file, or a chain: a file from row 0, then chunks, each starting where the one before
    ended), or an older full pickle of SB3's ``save_replay_buffer`` (our own files only: this unpickles)."""
    paths = [Path(p) for p in ([path] if isinstance(path, (str, Path)) else path)]
    with open(paths[0], "rb") as f:
        compressed = f.read(2) == b"\x1f\x8b"
    if not compressed and len(paths) == 1:
        model.load_replay_buffer(paths[0])
        return
    buffer: Any = None
    rows, full_rows = 0, {}
    for part_path in paths:
        with gzip.open(part_path, "rb") as f:
            payload = pickle.load(f)
        if not isinstance(payload, dict) or payload.get("format") != COMPACT_BUFFER_FORMAT:
            raise ValueError(f"{part_path} is not a replay buffer saved by sb3_cacc")
        state, start = payload["state"], payload.get("start", 0)  # files before chunks existed start at 0
        if start != rows or (buffer is not None and payload["class"] is not type(buffer)):
            raise ValueError(f"{part_path} holds rows from {start}, but the files before it end at row {rows}: "
                             "not one replay buffer's chain")
        if buffer is None:
            buffer = payload["class"].__new__(payload["class"])
            full_rows = {key: np.zeros((state["buffer_size"],) + state[key].shape[1:], dtype=state[key].dtype)
                         for key in payload["cut"]}
        for key in payload["cut"]:
            full_rows[key][start : payload["rows"]] = state[key]
            state[key] = full_rows[key]
        buffer.__dict__.update(state)  # the last file's counters (pos, full, ...) win
        rows = payload["rows"]
    assert buffer is not None
    buffer.device = model.device
    model.replay_buffer = buffer


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Delete the temporary files a killed atomic write left in ``folder`` (``.NAME.*.tmp*``).

    Returns what was removed. Call it only when no other process writes into ``folder``
    (e.g. when resuming a run).
    """
    removed = []
    for tmp in Path(folder).glob(".*.tmp*"):
        if tmp.is_file() and ".tmp" in tmp.name:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
                removed.append(tmp)
    return removed


def set_torch_threads(threads: int | None = None) -> None:
    """torch's CPU threads for this process: ``threads``, or 1 by default (``train``, ``tune``).

    torch's own default is one thread per core in every process; two runs on two cores then
    fight over them (the quick-start ``train`` took 314 s instead of 17 s beside another run).
    """
    if threads is not None and threads < 1:
        raise ValueError(f"--threads must be >= 1, got {threads}")
    import torch

    torch.set_num_threads(threads or 1)


__all__ = ["set_torch_threads", "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_write_with",
           "atomic_save_model", "atomic_save_replay_buffer", "load_replay_buffer", "remove_stale_temporaries",
           "COMPACT_BUFFER_FORMAT", "current_umask"]
