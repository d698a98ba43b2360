"""Checks of user-given arguments, shared by the command line and the Python API.

Every check runs before anything is built, compiled or simulated, and raises with a message
that names the argument and says how to fix it: :class:`TypeError` for a value of the wrong
type, :class:`ValueError` for a value out of range (the CLI prints either as ``jaxftc: error:
...`` and exits with status 2). This module imports neither JAX nor cvxpy.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping
from numbers import Integral, Real
from pathlib import Path
from typing import Any


def _is_int(v: Any) -> bool:
    return isinstance(v, Integral) and not isinstance(v, bool)


def _is_real(v: Any) -> bool:
    return isinstance(v, Real) and not isinstance(v, bool)


def count(v: Any, name: str, *, minimum: int = 1) -> int:
    """An integer ``minimum .. INT_MAX`` (run counts, chunk sizes)."""
    if not _is_int(v):
        raise TypeError(f"{name} must be an integer >= {minimum}, got {v!r} "
                        f"({type(v).__name__})")
    if v < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {v}")
    if v > INT_MAX:
        raise ValueError(f"{name} must be at most 2**31 - 1 = {INT_MAX}, got {v}; split the "
                         "work (several --seed values, or --chunk) instead")
    return int(v)


def real(v: Any, name: str, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, hi_open: bool = False, allow_none: bool = False) -> Any:
    """A finite real number in ``[lo, hi]`` (``lo_open``/``hi_open``: the open ends)."""
    if v is None and allow_none:
        return None
    if not _is_real(v):
        raise TypeError(f"{name} must be a number, got {v!r} ({type(v).__name__})")
    x = float(v)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    lo_s = "(" if lo_open else "["
    hi_s = ")" if hi_open else "]"
    lo_s = "(" if lo is None else lo_s
    hi_s = ")" if hi is None else hi_s
    rng = f"{lo_s}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}{hi_s}"
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise ValueError(f"{name} must lie in {rng}, got {x:g}")
    if hi is not None and (x > hi or (hi_open and x == hi)):
        raise ValueError(f"{name} must lie in {rng}, got {x:g}")
    return v


#: the largest seed: ``jax.random.key`` takes a signed 64-bit integer (a non-negative int64)
SEED_MAX = 2**63 - 1
#: the largest count of anything that becomes a JAX integer or array length (steps, hold
#: lengths, runs): a signed 32-bit integer
INT_MAX = 2**31 - 1


def seed(v: Any, name: str) -> int:
    """A random seed: a non-negative 64-bit signed integer, ``0 .. 2**63 - 1``
    (``jax.random.key(seed)``; realisation ``i`` uses ``fold_in(key(seed), i)``)."""
    if not _is_int(v):
        raise TypeError(f"{name} must be an integer >= 0, got {v!r} ({type(v).__name__})")
    if v < 0:
        raise ValueError(f"{name} must be an integer >= 0 (a random seed), got {v}; give a "
                         "non-negative seed")
    if v > SEED_MAX:
        raise ValueError(f"{name} must be at most 2**63 - 1 = {SEED_MAX} (a seed is a "
                         f"non-negative int64), got {v}; give a smaller seed")
    return int(v)


def probability(v: Any, name: str, *, allow_none: bool = True) -> Any:
    """A probability strictly between 0 and 1 (false-alarm rates, targets)."""
    return real(v, name, lo=0.0, hi=1.0, lo_open=True, hi_open=True, allow_none=allow_none)


def positive(v: Any, name: str, *, allow_none: bool = True) -> Any:
    """A finite number > 0 (horizons, scales)."""
    return real(v, name, lo=0.0, lo_open=True, allow_none=allow_none)


def scenario(sc: Any, name: str = "sc") -> Mapping:
    """A loaded scenario (a mapping), not a name or a path."""
    if isinstance(sc, str | Path):
        raise TypeError(f"{name} must be a loaded scenario (a dict), got {type(sc).__name__} "
                        f"{str(sc)!r}: pass jaxftc.scenarios.load({str(sc)!r})")
    if not isinstance(sc, Mapping):
        raise TypeError(f"{name} must be a loaded scenario (a dict from "
                        f"jaxftc.scenarios.load), got {type(sc).__name__}")
    return sc


def existing_file(path: Any, option: str) -> Path:
    """A file that exists (inputs: thresholds files, datasets, sweep files)."""
    p = Path(path)
    if p.is_dir():
        raise FileNotFoundError(f"{option} {path}: is a folder, not a file")
    if not p.is_file():
        raise FileNotFoundError(f"{option} {path}: no such file")
    return p


def writable_dir(path: Any, option: str) -> Path:
    """A folder that exists or can be made, and can be written (a probe file is made and
    removed there)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option} {path}: is a file, not a folder")
    _probe(p, f"{option} {path}: cannot write there", "choose a writable folder")
    return p


def writable(path: Any, option: str) -> Path | None:
    """Check up front that ``path`` can be written (its folder is created if missing and a
    probe file is made and removed there), so a finished result is never lost to a bad path,
    and that writing it destroys nothing: what is at ``path`` (a symlink followed to its
    target) must be a regular file or nothing, and its parent a folder (:func:`output_target`).
    ``None`` passes through."""
    if path is None:
        return None
    p = Path(path)
    if str(path) == "" or p.is_dir():
        raise ValueError(f"{option} {str(path)!r}: is a folder or empty; give a file name "
                         "(e.g. results.nc)")
    target = output_target(p, option)
    folder = target.parent if str(target.parent) else Path(".")
    _probe(folder, f"{option} {path}: cannot write to {folder}", "choose a writable path")
    return p


def output_target(path: Any, option: str = "output") -> Path:
    """The file an output ``path`` writes (a symlink resolved to its target), refused with a
    ``ValueError`` naming ``option`` when writing it would replace something that is not a
    regular file (a device, a FIFO, a socket, a folder) or when a parent is not a folder; a
    new file is written beside the target under a unique temporary name and renamed over it
    (:func:`jaxftc.io.save_dataset`), so nothing else at or near the path is touched."""
    import stat

    p = Path(path)
    target = p.resolve() if p.is_symlink() else p
    for parent in target.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{option} {path}: {parent} is not a folder; choose a path "
                             "inside a folder")
        if parent.exists():
            break
    try:
        mode = target.stat().st_mode
    except FileNotFoundError:
        return target
    except OSError as e:
        raise ValueError(f"{option} {path}: cannot inspect it ({e.strerror or e}); choose "
                         "another path") from None
    if not stat.S_ISREG(mode):
        kind = ("a folder" if stat.S_ISDIR(mode) else "a device" if stat.S_ISCHR(mode) or
                stat.S_ISBLK(mode) else "a FIFO (named pipe)" if stat.S_ISFIFO(mode) else
                "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        via = f" (the symlink's target {target})" if target != p else ""
        raise ValueError(f"{option} {path}{via} is {kind}, not a regular file: jaxftc "
                         "replaces only regular files; choose a file path")
    return target


def figure_formats() -> tuple[str, ...]:
    """The file suffixes matplotlib can save a figure as (matplotlib imported here)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(sorted(FigureCanvasBase.get_supported_filetypes()))


def figure_path(path: Any, option: str = "--plot") -> Path | None:
    """A writable figure path (:func:`writable`) whose suffix is a format matplotlib saves
    (``.png``, ``.pdf``, ``.svg``, ...), checked before anything runs. ``None`` passes."""
    if path is None:
        return None
    suffix = Path(path).suffix.lower().lstrip(".")
    formats = figure_formats()
    if suffix not in formats:
        got = f"'.{suffix}'" if suffix else "no suffix"
        raise ValueError(f"{option} {path}: {got} is not a figure format matplotlib writes; "
                         f"give one of {', '.join('.' + f for f in formats)} (e.g. plot.png)")
    return writable(path, option)


def _probe(folder: Path, what: str, fix: str) -> None:
    """Make ``folder`` (and its parents) and a probe file in it, and remove the file; a
    failure raises ``ValueError("{what} (reason); {fix}")``."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".jaxftc-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise ValueError(f"{what} ({e.strerror or e}); {fix}") from None


def signal_names(v: Any, name: str) -> tuple[str, ...]:
    """A tuple of signal names (``record=``, ``reduce=``, ``exceed=``): a sequence of
    strings, not one string (which would be read letter by letter)."""
    if isinstance(v, str):
        raise TypeError(f"{name} must be a tuple of signal names, got the string {v!r}; "
                        f"write {name}=({v!r},)")
    if not isinstance(v, list | tuple) or not all(isinstance(x, str) for x in v):
        raise TypeError(f"{name} must be a tuple of signal names (strings), got {v!r}")
    return tuple(v)


def build_args(sc: Any, *, record: Any = (), reduce: Any = (), exceed: Any = (),
               decimate: Any = None, t_final: Any = None) -> None:
    """The arguments of :func:`jaxftc.scenarios.build`, checked as the command line checks
    them (a loaded scenario, tuples of signal names, an integer ``decimate >= 0``, a positive
    finite ``t_final``)."""
    if isinstance(sc, str | Path):
        raise TypeError(f"build() takes a loaded scenario (a dict), got {type(sc).__name__} "
                        f"{str(sc)!r}: pass jaxftc.scenarios.load({str(sc)!r})")
    scenario(sc)
    for key, v in (("record", record), ("reduce", reduce), ("exceed", exceed)):
        signal_names(v, key)
    if decimate is not None:
        count(decimate, "decimate", minimum=0)
    positive(t_final, "t_final")
