"""Spreading a batch over devices: a map whose leading axis is sharded with `jax.shard_map`.

Every batch element (a scene of `render_batch`, a block of image rows of `render`) is independent,
so each device runs the program on its own slice of the batch, one element after another, and
nothing is communicated until the results are gathered. The elements run in turn (`lax.map`), not
vmapped: a vmapped tracer runs a buffer step wherever any element's chunk holds a ray, its
search's tests become selects running both branches and its buffer writes scatters. Multi-host: call
`jax.distributed.initialize()` in every process first; `jax.devices()` then lists the devices
of all hosts and the same code runs unchanged.
"""

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

AXIS = "batch"


def device_mesh(devices: Sequence[jax.Device] | None) -> Mesh | None:
    """A one-axis mesh over the distinct `devices` (None or a single device: no sharding)."""
    if devices is None or len(devices) == 1:
        return None
    return Mesh(np.array(devices), (AXIS,))


def _pad_to(x, size: int):
    """Repeat the last element along the leading axis to reach `size` (results are cut off)."""
    extra = size - x.shape[0]
    return x if extra == 0 else jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)])


def _each(fn: Callable, size: int) -> Callable:
    """`(batched, shared) -> vmap(fn, in_axes=(0, None))(batched, shared)`, computed as a
    `lax.map` over the `size` elements."""

    def mapped(batched, shared):
        if not jax.tree.leaves(batched):  # nothing stacked: every element is the same
            one = fn(batched, shared)
            return jax.tree.map(lambda y: jnp.broadcast_to(y, (size, *jnp.shape(y))), one)
        return jax.lax.map(lambda one: fn(one, shared), batched)

    return mapped


def map_batch(fn: Callable, batched, shared, size: int, mesh: Mesh | None):
    """`vmap(fn, in_axes=(0, None))(batched, shared)` over a batch of `size`, the batch axis
    sharded over `mesh`.

    `batched` is a pytree whose leaves share a leading batch axis of `size` (it may have none);
    `shared` is given whole to every element. The batch is padded to a multiple of the device
    count and cut back after.
    """
    if mesh is None:
        return _each(fn, size)(batched, shared)
    devices = mesh.devices.size
    local = -(-size // devices)
    padded = jax.tree.map(lambda x: _pad_to(x, local * devices), batched)
    sharded = jax.shard_map(
        _each(fn, local),
        mesh=mesh,
        in_specs=(PartitionSpec(AXIS), PartitionSpec()),
        out_specs=PartitionSpec(AXIS),
        check_vma=False,  # the tracer's loop carries start replicated (constants) and vary after
    )
    return jax.tree.map(lambda y: y[:size], sharded(padded, shared))
