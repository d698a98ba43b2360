"""What keeps a study's store on disk from being mixed or trusted blindly.

- :func:`locked`: an advisory lock (``fcntl.flock``) on ``<out>.lock`` beside ``--out``, held
  by a study as a ``with`` block from its first chunk until its result is written, and
  released on leaving it however it is left (an exception too; a killed process' lock is
  dropped by the kernel, so a killed study never blocks the next one). A second process on the same ``--out`` is refused at once with
  :class:`~jaxftc.errors.StudyLockedError`, naming the path and the holder's pid. The lock
  file stays (removing it would let two processes lock two different files).
- :func:`seal` / :func:`check`: every chunk carries its index, its realisation range and a
  SHA-256 of its content (every variable's and coordinate's name, dtype, shape and values);
  a chunk read back is used only when all of them match, so a chunk file copied over another
  one, truncated or altered is found and recomputed, never used.

NumPy only (no JAX, no xarray import).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from jaxftc.errors import StudyLockedError

#: the locks this process holds: {lock file path: [fd, depth]} (re-entrant within a process)
_HELD: dict[str, list] = {}


def lock_path(out: str | Path) -> Path:
    """The lock file of a study's ``out``: ``<out>.lock``."""
    return Path(str(out) + ".lock")


def lock(out: str | Path | None) -> None:
    """Take the study lock of ``out`` (no-op for None; re-entrant within one process); raise
    :class:`StudyLockedError` at once when another process holds it."""
    if out is None:
        return
    path = lock_path(out)
    key = str(path.resolve())
    if key in _HELD:
        _HELD[key][1] += 1
        return
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock (documented)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "unknown"
        os.close(fd)
        raise StudyLockedError(
            f"--out {out} is in use by another jaxftc study (pid {holder}, lock {path}); "
            "wait for it to finish, or choose another --out") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    _HELD[key] = [fd, 1]


def unlock(out: str | Path | None) -> None:
    """Release one hold of the lock of ``out`` (the file is unlocked at the last one)."""
    if out is None:
        return
    key = str(lock_path(out).resolve())
    held = _HELD.get(key)
    if held is None:
        return
    held[1] -= 1
    if held[1] <= 0:
        del _HELD[key]
        os.close(held[0])  # closing the descriptor drops the flock


@contextlib.contextmanager
def locked(out: str | Path | None) -> Iterator[None]:
    """``with locked(out): ...``: hold the study lock of ``out`` (:func:`lock`) for the
    block and release it (:func:`unlock`) on leaving it, also by an exception."""
    lock(out)
    try:
        yield
    finally:
        unlock(out)


def digest(ds: Any) -> str:
    """SHA-256 of a dataset's content: every data variable and coordinate, in name order, by
    name, dtype kind, shape and values (strings by their text), so a copy read back from
    NetCDF digests the same as the dataset written."""
    h = hashlib.sha256()
    for name in sorted(map(str, [*ds.data_vars, *ds.coords])):
        a = np.asarray(ds[name].values)
        h.update(f"|{name}|{a.shape}|".encode())
        if a.dtype.kind in "OUS":
            h.update("\0".join(map(str, a.ravel().tolist())).encode())
        else:
            a = a.astype(np.float64 if a.dtype.kind == "f" else np.int64)
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def seal(ds: Any, k: int, indices: np.ndarray) -> None:
    """Record in ``ds.attrs`` the chunk's index ``k``, its realisation range and its
    :func:`digest` (just before it is written)."""
    ds.attrs.update(chunk_index=int(k), realisation_first=int(indices[0]),
                    realisation_count=int(len(indices)))
    ds.attrs["content_sha256"] = digest(ds)


def check(ds: Any, k: int, indices: np.ndarray) -> str | None:
    """Why the chunk ``ds`` read back as chunk ``k`` of realisations ``indices`` cannot be
    used (None: it can)."""
    a = ds.attrs
    try:
        first, cnt, kk = (int(a["realisation_first"]), int(a["realisation_count"]),
                          int(a["chunk_index"]))
    except (KeyError, TypeError, ValueError):
        return "it records no chunk index or realisation range"
    want = (int(indices[0]), len(indices))
    if (first, cnt) != want or kk != k:
        return (f"it holds chunk {kk}, realisations {first}..{first + cnt - 1}, not "
                f"{want[0]}..{want[0] + want[1] - 1} (a chunk file copied or renamed)")
    real = np.asarray(ds["realisation"].values) if "realisation" in ds.coords else None
    if real is None or not np.array_equal(real, indices):
        return "its realisation coordinate is not the chunk's range"
    if a.get("content_sha256") != digest(ds):
        return "its content does not match its checksum (altered or damaged)"
    return None
