"""Running the batch functions over several devices: the point axis split over a 1-D mesh.

JAX's jit follows its inputs' shardings, so a triangulation whose pixel arrays are sharded along the point
axis (and whose cameras are replicated) runs on every device at once, each on its own rows, with no
communication: the per-point problems are independent. `shard_rows` pads N up to a multiple of the device
count (padding rows are NaN, hence invalid) so every device gets the same shape.
"""

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from flatport._typing import ArrayLike

AXIS = "points"


def point_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """1-D `Mesh` named "points" over `devices` (default: all of jax.devices())."""
    if devices is None:
        devs = list(jax.devices())
    elif isinstance(devices, str) or not hasattr(devices, "__iter__"):
        raise TypeError(f"devices must be a sequence of jax devices (e.g. jax.devices()), got {devices!r}")
    else:
        devs = list(devices)
    if not devs:
        raise ValueError("devices must name at least one jax device (e.g. jax.devices())")
    for d in devs:
        if not isinstance(d, jax.Device):
            raise TypeError(
                f"devices must be jax devices (e.g. jax.devices('cpu')), got {d!r} ({type(d).__name__})"
            )
    if len(set(devs)) != len(devs):
        raise ValueError(f"devices must not repeat a device, got {devs}")
    return Mesh(np.array(devs), (AXIS,))


def shard_rows(
    *arrays: ArrayLike, devices: Sequence[jax.Device] | None = None, fill: float = np.nan
) -> tuple[tuple[jax.Array, ...], int]:
    """Pad each (N, ...) array to a multiple of the device count with `fill` and split its rows over them.

    Returns (tuple of sharded arrays, N). Slice results back with [:N].
    """
    mesh = point_mesh(devices)
    k = mesh.size
    if not arrays:
        return (), 0
    n = arrays[0].shape[0]
    out = []
    for a in arrays:
        a = jnp.asarray(a)
        if a.shape[0] != n:
            raise ValueError(f"all arrays must have the same number of rows, got {a.shape[0]} and {n}")
        pad = (-n) % k
        if pad:
            a = jnp.concatenate([a, jnp.full((pad,) + a.shape[1:], fill, a.dtype)], axis=0)
        spec = PartitionSpec(AXIS, *([None] * (a.ndim - 1)))
        out.append(jax.device_put(a, NamedSharding(mesh, spec)))
    return tuple(out), n


def sharded(fn, mesh, n_replicated):
    """shard_map of fn(*args): the first `n_replicated` arguments (cameras, R, t) copied to every device, the
    rest (pixel arrays) split by rows, and a trailing scalar (sigma) replicated; outputs split by rows."""
    rows = PartitionSpec(AXIS)

    def run(*args):
        k = len(args) - n_replicated - 1
        specs = (PartitionSpec(),) * n_replicated + (rows,) * k + (PartitionSpec(),)
        return jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=rows)(*args)

    return run
