"""Sharding a batch of realisations over the devices (one host device per core on CPU, see
:mod:`jaxftc.runtime`; the GPUs on an accelerator machine).

Realisations are independent, so a batch splits along its leading axis: each device runs the
same compiled program on its share, with no communication until the results are gathered.
A batch that does not divide by the device count is padded with copies of its last
realisation, and the copies are dropped from the results: every realisation's numbers are
those of an unsharded run, bit for bit (nothing is reduced across the batch).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np


def device_count() -> int:
    """Devices a batch is sharded over (all devices of all processes)."""
    return jax.device_count()


def batch_sharding(shard: bool = True) -> jax.sharding.NamedSharding | None:
    """Sharding of a leading batch axis over every device (None: one device, or ``shard``
    False). The same object for every leaf, batch-size independent."""
    devs = jax.devices()
    if not shard or len(devs) < 2:
        return None
    mesh = jax.sharding.Mesh(np.asarray(devs), ("r",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("r"))


def padded_size(n: int, sharding: jax.sharding.NamedSharding | None) -> int:
    """``n`` rounded up to a multiple of the devices of ``sharding`` (``n`` if None)."""
    if sharding is None:
        return n
    d = sharding.mesh.size
    return -(-n // d) * d


def _is_key(x: Any) -> bool:
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def pad_leading(x: Any, n: int) -> Any:
    """``x`` with its leading axis padded to ``n`` by repeating its last element: a NumPy or
    JAX array (padded on the host, returned as NumPy; a weak-typed JAX array stays one), or
    a typed key array."""
    b = np.shape(x)[0] if not isinstance(x, jax.Array) else x.shape[0]
    if b == n:
        return x
    if b == 0:
        raise ValueError("cannot pad an empty batch")
    if b > n:
        raise ValueError(f"batch of {b} is larger than the padded size {n}")
    idx = np.concatenate([np.arange(b), np.full(n - b, b - 1)])
    if _is_key(x):  # gathered on the host: no program to compile
        data = np.asarray(jax.random.key_data(x))[idx]
        return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
    if getattr(x, "weak_type", False):
        return x[idx]
    return np.asarray(x)[idx]


def _global(x: Any, sharding: jax.sharding.NamedSharding) -> jax.Array:
    """``x`` (the same value in every process) as an array on ``sharding``: each process
    provides its own devices' shards (``jax.make_array_from_callback``), cut on the host (a
    JAX array is copied out first, a key array as its key data): resharding an array on the
    device would compile a slicing program per shape, 0.02-0.3 s each on a cold cache."""
    if isinstance(x, jax.Array) and x.sharding == sharding:
        return x
    if jax.process_count() == 1 and getattr(x, "weak_type", False):
        return jax.device_put(x, sharding)  # a host copy would drop the weak type
    if _is_key(x):
        data = np.asarray(jax.random.key_data(x))
        arr = jax.make_array_from_callback(data.shape, sharding, lambda i: data[i])
        return jax.random.wrap_key_data(arr, impl=jax.random.key_impl(x))
    xn = np.asarray(x)
    return jax.make_array_from_callback(xn.shape, sharding, lambda i: xn[i])


def put_batched(leaves: list, axes: list, n: int,
                sharding: jax.sharding.NamedSharding | None) -> list:
    """Pad the batched leaves (axis 0; ``axes[i]`` None: shared) to ``n`` and place them on
    ``sharding``; shared leaves are left as they are (``jit`` replicates them), or, across
    several processes (``jax.distributed``), replicated over the global mesh explicitly."""
    out = []
    for x, a in zip(leaves, axes, strict=True):
        if a is None:
            if sharding is not None and jax.process_count() > 1:
                x = _global(x, jax.sharding.NamedSharding(sharding.mesh,
                                                          jax.sharding.PartitionSpec()))
            out.append(x)
            continue
        if a != 0:
            raise ValueError(f"only a leading batch axis (0) can be sharded, got axis {a}")
        x = pad_leading(x, n)
        out.append(_global(x, sharding) if sharding is not None else x)
    return out


def shard_inputs(dyn: list, axes: list, keys: Any, shard: bool = True) -> tuple:
    """``(dyn, keys, sharding)``: the batched leaves ``dyn`` (vmap axes ``axes``) and the
    realisation keys (B,) padded and placed on :func:`batch_sharding` (unchanged, with
    sharding None, on one device or for a batch of one)."""
    b = keys.shape[0]
    sh = batch_sharding(shard and b > 1)
    if sh is not None:
        n = padded_size(b, sh)
        dyn = put_batched(dyn, axes, n, sh)
        keys = put_batched([keys], [0], n, sh)[0]
    return dyn, keys, sh


def gather(tree: Any, b: int, sharding: jax.sharding.NamedSharding | None) -> Any:
    """The results of a sharded batch for the caller: gathered from every process
    (``jax.distributed``, as NumPy) and cut back to the ``b`` real realisations."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        tree = multihost_utils.process_allgather(tree, tiled=True)
    return tree if sharding is None else unpad(tree, b)


def unpad(tree: Any, b: int) -> Any:
    """Every leaf of ``tree`` (leading batch axis) cut back to its first ``b`` elements."""
    return jax.tree_util.tree_map(lambda v: v[:b] if v.shape[0] != b else v, tree)
