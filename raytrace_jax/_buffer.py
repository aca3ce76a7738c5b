"""The ray buffer between levels, as both the search and the replay walk it.

Every step of the levels' `lax.scan` traces `cap` rays: the primary level takes ceil(n / cap)
steps, one per slice (`chunks`) of the n primary rays, and each later level one step, on the
buffer the level before filled. So whatever the capacity, every step is the same program.

A step writes its children into the next level's buffer at their `slots`, filling it from both
ends: the children that count from the front, in order, and the spare ones (weight 0) from the
back, where the counted ones leave room. A counted child of a later step of the primary level
may take the slot of an earlier spare one: spare rays never take a slot from a ray that counts.
"""

import jax
import jax.numpy as jnp

from ._custom_types import Array, Bool, Int
from ._level import Rays, pad

# Slots and counts are int32: a level's children (two a ray) and the out-of-range slots of the
# dropped ones (`slots`) stay well below 2^31 for up to this many primary rays.
MAX_RAYS = 2**31 // 8


def check_ray_count(n: int, what: str) -> None:
    """ValueError, before anything is traced, when `what` asks for more rays than `MAX_RAYS`."""
    if n > MAX_RAYS:
        raise ValueError(
            f"{what} is {n:,} rays, more than the {MAX_RAYS:,} that the ray buffers index"
        )


def chunks(rays: Rays, cap: int) -> Rays:
    """The primary rays (n,) as ceil(n / cap) slices of `cap` (a leading axis), the last padded
    with inactive rays."""
    k = -(-rays.active.shape[0] // cap)
    return jax.tree.map(lambda x: x.reshape(k, cap, *x.shape[1:]), pad(rays, k * cap))


def step_rays(primary: Rays, step: Array, buffer: Rays) -> Rays:
    """The rays (cap,) that `step` traces: its slice of the `primary` chunks while there are,
    else the `buffer` that the level before filled."""
    own = jax.tree.map(lambda x: jax.lax.dynamic_index_in_dim(x, step, keepdims=False), primary)
    k = primary.active.shape[0]
    return jax.tree.map(lambda x, y: jnp.where(step < k, x, y), own, buffer)


def slots(counted: Array, spare: Array, filled: Array, spared: Array, cap: int):
    """Where in the next buffer (cap,) each child (m,) of a step goes, and the new counts of
    counted children (`filled`: those past cap are dropped) and of spare ones kept (`spared`).
    The counted from slot `filled` up, the spare from slot cap - 1 - `spared` down while above
    the counted; cap + its index (distinct, out of range: not kept) for the others."""
    m = counted.shape[0]
    to_front = filled + jnp.cumsum(counted, dtype=jnp.int32) - 1
    filled = filled + jnp.sum(counted, dtype=jnp.int32)
    to_back = cap - spared - jnp.cumsum(spare, dtype=jnp.int32)
    kept = spare & (to_back >= filled)
    gone = cap + jnp.arange(m, dtype=jnp.int32)
    dest = jnp.where(counted & (to_front < cap), to_front, jnp.where(kept, to_back, gone))
    return dest, filled, spared + jnp.sum(kept, dtype=jnp.int32)


def put(buffer: Rays, dest: Int[Array, " m"], children: Rays) -> Rays:
    """The buffer with the `children` (m,) written to their slots `dest` (distinct; out of
    range: dropped)."""
    write = lambda b, c: b.at[dest].set(c, mode="drop", unique_indices=True)
    return jax.tree.map(write, buffer, children)


def occupied(cap: int, filled: Array, spared: Array) -> Bool[Array, " cap"]:
    """The slots of a buffer that hold a ray: the first `filled`, the last `spared`."""
    slot = jnp.arange(cap, dtype=jnp.int32)
    return (slot < filled) | (slot >= cap - spared)


def empty(like: Rays, size: int) -> Rays:
    """A batch of `size` inactive rays shaped like `like`'s (zeros everywhere)."""
    return jax.tree.map(lambda x: jnp.zeros((size, *x.shape[1:]), x.dtype), like)
