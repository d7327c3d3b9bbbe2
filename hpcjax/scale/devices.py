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


def process_mesh(per_process: int | None = None) -> jax.sharding.Mesh:
    """A ('trials',) mesh over the first `per_process` local devices of every process (default:
    all), process by process, so each process's rows of the trial axis are contiguous."""
    by_proc: dict[int, list] = {}
    for d in jax.devices():
        by_proc.setdefault(d.process_index, []).append(d)
    k = min(len(v) for v in by_proc.values()) if per_process is None else int(per_process)
    short = {p: len(v) for p, v in by_proc.items() if len(v) < k}
    if k < 1 or short:
        raise ValueError(f"asked for {k} devices per process; processes have {({p: len(v) for p, v in by_proc.items()})}")
    devs = [d for p in sorted(by_proc) for d in sorted(by_proc[p], key=lambda d: d.id)[:k]]
    return mesh(len(devs), devices=devs)


def put_global(tree, m: jax.sharding.Mesh):
    """Host arrays (the same full copy on every process) -> global jax.Arrays split over the
    mesh's trial axis; each process places only the rows of its own devices."""
    s = trial_sharding(m)

    def one(a):
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, s, lambda idx: a[idx])

    return jax.tree.map(one, tree)


def local_rows(tree) -> tuple[np.ndarray, object]:
    """(row indices, numpy tree) of the trial-axis rows this process holds (all of them in a
    single process), in ascending order; works on global arrays spanning several processes."""
    leaves, treedef = jax.tree.flatten(tree)
    if not leaves:
        raise ValueError("local_rows: empty tree")
    rows, out = None, []
    for a in leaves:
        parts = {}
        for sh in a.addressable_shards:
            sl = sh.index[0] if sh.index else slice(None)
            start, stop, _ = sl.indices(a.shape[0])
            parts.setdefault(start, (stop, sh.data))  # replicated copies: keep one
        starts = sorted(parts)
        r = np.concatenate([np.arange(s, parts[s][0]) for s in starts])
        if rows is None:
            rows = r
        elif not np.array_equal(rows, r):
            raise ValueError("local_rows: leaves are split differently over the trial axis")
        out.append(np.concatenate([np.asarray(parts[s][1]) for s in starts], axis=0))
    return rows, jax.tree.unflatten(treedef, out)
