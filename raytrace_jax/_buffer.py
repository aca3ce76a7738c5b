"""The ray buffer between levels, as both the search and the replay walk it.

Every step of the levels' `lax.scan` traces `cap` rays: the primary level takes ceil(n / cap)
steps, one per slice (`chunks`) of the n primary rays, and each later level one step, on the
buffer the level before filled. A step's children go to `slots` of a *pool* of 2 cap rays: those
that count to the next free slot of the first half, the spare ones (weight 0) to the next of the
second. A level's last step `close`s the pool: the counted children first, then spare ones in the
slots left, form the next level's buffer, which the pool then holds in its first half (the second
empty). So whatever the capacity, every step is the same program.
"""

import jax
import jax.numpy as jnp

from ._custom_types import Array, Int
from ._level import Rays, pad


def chunks(rays: Rays, cap: int) -> Rays:
    """The primary rays (n,) as ceil(n / cap) slices of `cap` (a leading axis), the last padded
    with inactive rays."""
    k = -(-rays.active.shape[0] // cap)
    return jax.tree.map(lambda x: x.reshape(k, cap, *x.shape[1:]), pad(rays, k * cap))


def step_rays(primary: Rays, step: Array, pool: Rays) -> Rays:
    """The rays (cap,) that `step` traces: its slice of the `primary` chunks while there are,
    else the buffer that the level before left in the `pool`."""
    own = jax.tree.map(lambda x: jax.lax.dynamic_index_in_dim(x, step, keepdims=False), primary)
    cap = primary.active.shape[1]
    return select(step < primary.active.shape[0], own, jax.tree.map(lambda x: x[:cap], pool))


def slots(counted: Array, spare: Array, filled: Array, spared: Array, cap: int):
    """Where in the pool (2 cap,) each child (m,) of a step goes: the `counted` ones from slot
    `filled`, the `spare` ones from slot cap + `spared`, in order; 2 cap + its index (distinct,
    out of range: not kept) for the others and those past their half. With the new counts."""
    m = counted.shape[0]
    rank_c = jnp.cumsum(counted, dtype=jnp.int32) - 1 + filled
    rank_s = jnp.cumsum(spare, dtype=jnp.int32) - 1 + spared
    gone = 2 * cap + jnp.arange(m, dtype=jnp.int32)
    dest = jnp.where(spare & (rank_s < cap), cap + rank_s, gone)
    dest = jnp.where(counted & (rank_c < cap), rank_c, dest)
    count = lambda mask: jnp.sum(mask, dtype=jnp.int32)
    return dest, filled + count(counted), spared + count(spare)


def put(pool: Rays, dest: Int[Array, " m"], children: Rays) -> Rays:
    """The pool with the `children` (m,) written to their slots `dest` (distinct; out of range:
    dropped)."""
    write = lambda p, c: p.at[dest].set(c, mode="drop", unique_indices=True)
    return jax.tree.map(write, pool, children)


def close(pool: Rays, filled: Array, spared: Array | None = None) -> Rays:
    """The pool after a level's last step: the next level's buffer (the `filled` counted
    children, past cap dropped, then spare ones) in its first half, the second empty. `active`
    marks the buffer's rays if `spared` is given (the search; the replay reads them from the
    record)."""
    cap = pool.active.shape[0] // 2
    slot = jnp.arange(cap, dtype=jnp.int32)
    index = jnp.where(slot < filled, slot, cap + slot - jnp.minimum(filled, cap))
    buffer = jax.tree.map(lambda x: x[index], pool)
    if spared is not None:
        buffer = buffer._replace(active=slot < filled + spared)
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.zeros_like(x)]), buffer)


def select(mask: Array, a: Rays, b: Rays) -> Rays:
    """`a` where `mask` (), else `b`."""
    return jax.tree.map(lambda x, y: jnp.where(mask, x, y), a, b)


def empty(like: Rays, size: int) -> Rays:
    """A batch of `size` inactive rays shaped like `like`'s (zeros everywhere)."""
    return jax.tree.map(lambda x: jnp.zeros((size, *x.shape[1:]), x.dtype), like)
