"""The LMI solutions on disk: a solve of the same problem in a later process is read back, not
solved again (and cvxpy, 1-1.5 s to import, is not imported at all).

:func:`stored` wraps a solver function whose arguments are arrays, numbers, strings, booleans
and ``None``: the key is a SHA-256 of every argument (arrays by their bytes, shape and dtype;
floats by their exact hexadecimal form), the source text of the solver's module and the
versions of jaxftc, numpy, cvxpy and Clarabel, so a change of any of them solves afresh. The
answer is kept as JSON (arrays as the hexadecimal of their bytes, floats as ``float.hex``), so
it reads back bit for bit; the file is data, never executed or unpickled. An answer read back
has ``"stored": True`` in its info dict.

The folder is ``<compile cache>/jaxftc-design`` (:mod:`jaxftc.runtime`: by default
``~/.cache/jaxftc/xla/jaxftc-design``); turning the compilation cache off
(``--no-compile-cache``, ``JAXFTC_COMPILE_CACHE=off``) turns this off too. A file that cannot
be read or written is ignored: the problem is then solved as usual.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import json
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from jaxftc import runtime

#: bump when the stored layout changes
FORMAT = 2


def folder() -> Path | None:
    """The folder of the stored solutions, or None when the compilation cache is off."""
    return runtime.cache_folder("jaxftc-design")


def encode(x: Any) -> Any:
    """``x`` as JSON data that :func:`decode` turns back into an equal value, bit for bit
    (NumPy scalars come back as Python numbers)."""
    if isinstance(x, np.ndarray):
        a = np.ascontiguousarray(x)
        return {"nd": a.tobytes().hex(), "shape": list(a.shape), "dtype": a.dtype.str}
    if x is None or isinstance(x, (str, bool, np.bool_)):
        return {"v": x if x is None or isinstance(x, str) else bool(x)}
    if isinstance(x, (int, np.integer)):
        return {"i": int(x)}
    if isinstance(x, (float, np.floating)):
        return {"f": float.hex(float(x))}
    if isinstance(x, (complex, np.complexfloating)):
        return {"c": [float.hex(x.real), float.hex(x.imag)]}
    if isinstance(x, (tuple, list)):
        return {"t" if isinstance(x, tuple) else "l": [encode(v) for v in x]}
    if isinstance(x, dict):
        return {"d": [[str(k), encode(v)] for k, v in x.items()]}
    raise TypeError(f"cannot store a {type(x).__name__}")


def decode(x: Any) -> Any:
    """The inverse of :func:`encode`."""
    if "nd" in x:
        return np.frombuffer(bytes.fromhex(x["nd"]), dtype=np.dtype(x["dtype"])).reshape(
            x["shape"]).copy()
    (tag, v), = x.items()
    if tag == "v":
        return v
    if tag == "i":
        return int(v)
    if tag == "f":
        return float.fromhex(v)
    if tag == "c":
        return complex(float.fromhex(v[0]), float.fromhex(v[1]))
    if tag in ("t", "l"):
        out = [decode(e) for e in v]
        return tuple(out) if tag == "t" else out
    if tag == "d":
        return {k: decode(e) for k, e in v}
    raise ValueError(f"unknown stored tag {tag!r}")


def _key(fn: Callable, args: tuple, kwargs: dict) -> str:
    bound = inspect.signature(fn).bind(*args, **kwargs)
    bound.apply_defaults()
    src = Path(inspect.getsourcefile(fn) or "").read_bytes()
    from jaxftc import __version__

    ident = {"format": FORMAT, "function": f"{fn.__module__}.{fn.__qualname__}",
             "args": encode(dict(bound.arguments)),
             "source": hashlib.sha256(src).hexdigest(), "jaxftc": __version__,
             "numpy": np.__version__, "cvxpy": runtime.dist_version("cvxpy"),
             "clarabel": runtime.dist_version("clarabel"), "machine": platform.machine()}
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()


def _digest(key: str, result: Any) -> str:
    """Hex of :func:`jaxftc.runtime.digest` of a stored answer's key and its encoded content
    (sorted-key JSON text, UTF-8)."""
    return runtime.digest(key, json.dumps(result, sort_keys=True).encode()).hex()


def _read(path: Path, key: str) -> Any | None:
    """The answer stored at ``path`` when it records ``key`` and its checksum matches, else
    None (truncated, altered, or a file of another key: solved afresh and replaced, warned
    about once)."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        runtime.damaged("design", path)
        return None
    try:
        if data.get("format") != FORMAT:
            return None
        if data.get("key") != key or data.get("sha256") != _digest(key, data["result"]):
            runtime.damaged("design", path)
            return None
        return decode(data["result"])
    except (ValueError, KeyError, TypeError, AttributeError):
        runtime.damaged("design", path)
        return None


def _write(path: Path, key: str, result: Any) -> None:
    try:
        enc = encode(result)
        text = json.dumps({"format": FORMAT, "key": key, "sha256": _digest(key, enc),
                           "result": enc})
    except TypeError:  # an answer this store cannot keep
        return
    runtime.write_atomic(path, text.encode("utf-8"))


def stored(fn: Callable) -> Callable:
    """Keep the answers of ``fn`` (a deterministic solve returning arrays, numbers, strings
    and dicts of them) on disk; see the module docstring. A returned info dict (the last
    element of a tuple answer) read back gets ``"stored": True``."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        where = folder()
        if where is None:
            return fn(*args, **kwargs)
        try:
            key = _key(fn, args, kwargs)
            path = where / f"{fn.__name__}-{key}.json"
        except TypeError:  # an argument this store cannot key: solve as usual
            return fn(*args, **kwargs)
        hit = _read(path, key)
        if hit is not None:
            if isinstance(hit, tuple) and hit and isinstance(hit[-1], dict):
                hit = (*hit[:-1], {**hit[-1], "stored": True})
            return hit
        out = fn(*args, **kwargs)
        _write(path, key, out)
        return out

    return wrapper
