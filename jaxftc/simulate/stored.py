"""Traced programs on disk: a later process loads the closed loop's block program instead of
tracing it again.

JAX's persistent compilation cache (:mod:`jaxftc.runtime`) skips XLA's compile of a program
seen before, but every process still traces and lowers it first: for the closed loop's block
program (:func:`jaxftc.simulate.batch.run_batch`) that is 1.1-1.5 s of Python per batch shape,
holding the GIL, before a warm command runs anything. :func:`lower` exports the program once
(``jax.export``: the lowered StableHLO with its shardings) and keeps it in
``<compile cache>/jaxftc-trace``; a later process with the same key deserializes it (a few
milliseconds) and lowers only a call to it (~0.1 s). Both processes compile the same module,
so the second one also finds the first one's executable in the compilation cache.

Every program goes through the export, stored or not, so results never depend on whether a
file was found. The key is a SHA-256 of: the program's name, its static arguments (the caller's
``static`` text: the spec, the folded constants' digest, the batch axes), every input's
shape, dtype and sharding, the input tree, the output sharding and donation, the source text
of the whole jaxftc package, the versions of jax, jaxlib and numpy, and JAX's configuration
(x64, PRNG implementation, ...). A change of any of them traces afresh. The file is a
serialized ``jax.export.Exported`` (flatbuffers and StableHLO bytecode): data, never executed
by Python or unpickled, sealed with the SHA-256 of its key and content
(:func:`jaxftc.runtime.seal`): a file that cannot be read, is truncated, was written under
another key (swapped) or does not match its inputs is ignored and replaced (one warning per
process); one that cannot be written is skipped. The key holds no path: a cache folder moved
elsewhere (``JAXFTC_COMPILE_CACHE=DIR``) is found again. Turning the compilation cache off
(``--no-compile-cache``, ``JAXFTC_COMPILE_CACHE=off``) turns the store off too, and so does
a run over several processes (``--distributed``).
"""

from __future__ import annotations

import functools
import hashlib
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxftc import runtime

#: bump when the stored layout or the key changes
FORMAT = 2

#: JAX configuration entries that do not change a traced program (caches, logging, timeouts)
_CONFIG_IGNORED = re.compile(r"cache|log|timeout|traceback|pprint|dump|transfer|visible_devices"
                             r"|explain|profile|preemption|topology")

#: counts of this process' loads and stores (``--json`` reports them)
STATS = runtime.TRACE_STATS

# JAX's compilation cache, the trace store's neighbour, verified the same way
runtime.verify_compile_cache()


def folder() -> Path | None:
    """The folder of the stored programs, or None when the store is off (no compilation cache,
    or several processes)."""
    return None if jax.process_count() > 1 else runtime.cache_folder("jaxftc-trace")


@functools.cache
def _environment() -> str:
    """The digest of what every traced program depends on besides its own arguments: the
    package's source text and the library versions."""
    h = hashlib.sha256(f"jaxftc-trace {FORMAT}".encode())
    root = Path(__file__).resolve().parents[1]
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    for dist in ("jax", "jaxlib", "numpy"):
        h.update(f"{dist}={runtime.dist_version(dist)};".encode())
    return h.hexdigest()


def _config() -> str:
    return repr(sorted((k, repr(v)) for k, v in jax.config.values.items()
                       if not _CONFIG_IGNORED.search(k)))


def _abstract(x: Any) -> jax.ShapeDtypeStruct:
    """The input's shape and dtype, with its sharding when it spans several devices."""
    s = getattr(x, "sharding", None)
    if s is not None and len(s.device_set) < 2:
        s = None
    return jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=s,
                                weak_type=bool(getattr(x, "weak_type", False)))


def key_of(name: str, static: str, leaves: list, in_tree: Any, out_shardings: Any,
           donate: tuple[int, ...]) -> str:
    """The store's key of one program (see the module docstring)."""
    h = hashlib.sha256(_environment().encode())
    h.update(f"|{name}|{static}|{in_tree}|{out_shardings}|{donate}|{jax.default_backend()}"
             .encode())
    for x in leaves:
        a = _abstract(x)
        h.update(f"|{a.shape}{a.dtype}{a.weak_type}{a.sharding}".encode())
    h.update(_config().encode())
    return h.hexdigest()


def _read(path: Path, key: str):
    """The export stored at ``path`` when its seal (:func:`jaxftc.runtime.seal`) matches
    ``key`` and its content, else None (a truncated, altered or swapped file: traced afresh
    and replaced, warned about once)."""
    try:
        data = runtime.unseal(key, path.read_bytes())
        if data is None:
            runtime.damaged("trace", path)
            return None
        return jax.export.deserialize(bytearray(data))
    except Exception:  # a missing or unreadable file: trace afresh
        return None


class Flat:
    """A lowered program whose inputs and outputs are the flat leaves of the caller's trees;
    ``compile()`` returns ``f(*args) -> tree`` that flattens the arguments and rebuilds the
    output with ``out_tree`` (``f.compiled``: the XLA executable, for inspection)."""

    def __init__(self, lowered, out_tree: Any):
        self.lowered = lowered
        self.out_tree = out_tree

    def compile(self) -> Callable:
        compiled = self.lowered.compile()
        out_tree = self.out_tree

        def call(*args):
            return jax.tree_util.tree_unflatten(out_tree,
                                                compiled(*jax.tree_util.tree_leaves(args)))

        call.compiled = compiled
        return call


def lower(name: str, fn: Callable, args: tuple, static: str, out_tree: Any, *,
          out_shardings: Any = None, donate: tuple[int, ...] = ()) -> Flat:
    """Lower ``fn(*args)`` (``args``: a tuple of pytrees of arrays or ``ShapeDtypeStruct``;
    ``fn``'s static arguments bound, and described by ``static``) through ``jax.export``,
    loading the export from the store when it holds this key and storing it otherwise.

    ``out_tree``: the tree structure of ``fn``'s output (its leaves come back flat);
    ``out_shardings``: the sharding of every output (None: the default placement);
    ``donate``: positions in ``args`` whose buffers the program may reuse.
    """
    leaves, in_tree = jax.tree_util.tree_flatten(args)
    starts = np.cumsum([0] + [len(jax.tree_util.tree_leaves(a)) for a in args])
    donated = tuple(i for p in donate for i in range(starts[p], starts[p + 1]))
    kw = {} if out_shardings is None else {"out_shardings": out_shardings}
    where = folder()
    path = key = None
    if where is not None:
        key = key_of(name, static, leaves, in_tree, out_shardings, donated)
        path = where / (key + ".jaxexport")
    exported = _read(path, key) if path is not None and path.exists() else None
    if exported is not None:
        try:
            lowered = jax.jit(exported.call, donate_argnums=donated, **kw).lower(*leaves)
            STATS["loaded"] += 1
            return Flat(lowered, out_tree)
        except Exception:  # does not fit these inputs after all: trace afresh
            exported = None

    traced = []

    def flat(*xs):
        out = fn(*jax.tree_util.tree_unflatten(in_tree, xs))
        traced.append(jax.tree_util.tree_structure(out))
        return jax.tree_util.tree_leaves(out)

    flat.__name__ = name
    exported = jax.export.export(jax.jit(flat, donate_argnums=donated, **kw))(
        *[_abstract(x) for x in leaves])
    if traced[0] != out_tree:  # the caller's description of the output is wrong
        raise RuntimeError(f"{name}: traced output {traced[0]} is not the expected "
                           f"{out_tree}")
    STATS["traced"] += 1
    if path is not None and runtime.write_atomic(path, runtime.seal(key, bytes(
            exported.serialize()))):
        STATS["stored"] += 1
    lowered = jax.jit(exported.call, donate_argnums=donated, **kw).lower(*leaves)
    return Flat(lowered, out_tree)
