"""The trial axis over devices: a 1-D mesh ('trials',) of AxisType.Auto (MJX needs Auto axes),
batches padded to a multiple of the device count, and arrays placed with NamedSharding so a
jitted vmap over trials runs one shard per device with no change to the program."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, NamedSharding, PartitionSpec

AXIS = "trials"


def mesh(n_devices: int | None = None, devices=None) -> jax.sharding.Mesh:
    """A ('trials',) mesh over the first n_devices of `devices` (default: all JAX devices)."""
    devices = list(jax.devices() if devices is None else devices)
    n = len(devices) if n_devices is None else int(n_devices)
    if not 1 <= n <= len(devices):
        raise ValueError(f"asked for {n} devices, JAX sees {len(devices)}")
    return jax.make_mesh((n,), (AXIS,), axis_types=(AxisType.Auto,), devices=devices[:n])


def padded_size(n: int, n_devices: int) -> int:
    """The smallest multiple of n_devices that holds n trials."""
    return -(-n // n_devices) * n_devices


def pad(tree, size: int):
    """Pad every leaf's leading (trial) axis to `size` by repeating its last trial; the
    padded lanes compute real but discarded results, so each true lane's result is unchanged."""

    def one(a):
        a = np.asarray(a) if not isinstance(a, jax.Array) else a
        extra = size - a.shape[0]
        if extra < 0:
            raise ValueError(f"cannot pad {a.shape[0]} trials to {size}")
        if extra == 0:
            return a
        tail = jnp.repeat(a[-1:], extra, axis=0) if isinstance(a, jax.Array) else np.repeat(a[-1:], extra, axis=0)
        return (jnp if isinstance(a, jax.Array) else np).concatenate([a, tail], axis=0)

    return jax.tree.map(one, tree)


def trial_sharding(m: jax.sharding.Mesh) -> NamedSharding:
    """Leading axis split over the mesh, everything else replicated."""
    return NamedSharding(m, PartitionSpec(AXIS))


def shard(tree, m: jax.sharding.Mesh):
    """Place every leaf with its leading (trial) axis split over the mesh."""
    s = trial_sharding(m)
    return jax.tree.map(lambda a: jax.device_put(a, s), tree)
