"""The ray buffer between levels, as both the search and the replay walk it.

Every level's rays are cut into *chunks* of `size` rays, one step per chunk: ceil(n / size) for
the n primary rays (`primary_chunks`), then `per_level` for each later level, on the buffer of
`per_level x size` slots the level before filled (`Schedule`). The search's `lax.while_loop`
visits only the steps whose chunk holds rays (`Schedule.next_step`); the replay's `lax.scan`
takes every step and skips the empty ones' work (`lax.cond`). So the work follows the rays that
exist, and whatever the capacity, every step is the same program. Each step's write into the
buffer still copies it on XLA:CPU, so a buffer much larger than a scene needs costs some time.

A step writes its children into the next level's buffer at their `slots`, filling it from both
ends: the children that count from the front, in order, and the spare ones (weight 0) from the
back, within the last chunk, where the counted ones leave room. A counted child of a later step
may take the slot of an earlier spare one: spare rays never take a slot from a ray that counts.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Bool, Int
from ._level import Rays, pad

# Slots and counts are int32: a level's children (two a ray) and the out-of-range slots of the
# dropped ones (`slots`) stay well below 2^31 for up to this many primary rays.
MAX_RAYS = 2**31 // 8

# A level's buffer is cut into at most MAX_CHUNKS chunks of at least MIN_CHUNK rays: fine enough
# that a level a quarter full costs about a quarter of a full one, coarse enough that each step
# amortises its fixed cost.
MAX_CHUNKS = 8
MIN_CHUNK = 8192


def check_ray_count(n: int, what: str) -> None:
    """ValueError, before anything is traced, when `what` asks for more rays than `MAX_RAYS`."""
    if n > MAX_RAYS:
        raise ValueError(
            f"{what} is {n:,} rays, more than the {MAX_RAYS:,} that the ray buffers index"
        )


class Schedule(NamedTuple):
    """The steps of the levels' scan for n primary rays, a buffer of `slots` (per_level x size)
    and `depth` levels after the primary one: per step, its `level` and the `chunk` of that
    level's rays it traces (int arrays (steps,))."""

    size: int
    per_level: int
    level: np.ndarray
    chunk: np.ndarray

    @property
    def slots(self) -> int:
        return self.per_level * self.size

    @classmethod
    def of(cls, n: int, cap: int, depth: int) -> "Schedule":
        """The schedule for a buffer of at least `cap` slots (rounded up to whole chunks)."""
        per_level = min(MAX_CHUNKS, math.ceil(cap / MIN_CHUNK))
        return cls.of_chunks(n, math.ceil(cap / per_level), per_level, depth)

    @classmethod
    def of_chunks(cls, n: int, size: int, per_level: int, depth: int) -> "Schedule":
        """The schedule for chunks of `size` rays, `per_level` a level after the primary one."""
        counts = [math.ceil(n / size)] + [per_level] * depth
        level = np.repeat(np.arange(depth + 1), counts)
        chunk = np.concatenate([np.arange(c) for c in counts])
        return cls(size, per_level, level, chunk)

    def level_start(self, level: Array, held: tuple[Array, Array]) -> Array:
        """The first step of `level` that holds a ray, for its counts `held` (filled, spared),
        or the number of steps (none: the search ends)."""
        steps = len(self.level)
        filled, spared = held
        first = self.chunks(0) + (level - 1) * self.per_level  # a level > 0's chunk 0
        start = jnp.where(filled > 0, first, first + self.per_level - 1)
        empty = (filled <= 0) & (spared <= 0)
        return jnp.where(empty | (level > self.level[-1]), steps, start).astype(jnp.int32)

    def next_step(self, step: Array, held: tuple[Array, Array]) -> Array:
        """The step after `step` within its level that holds a ray, for the level's counts
        `held` (filled, spared: the counted rays from chunk 0, the spare ones in the last),
        or the number of steps where the level has no more."""
        steps, k = len(self.level), self.chunks(0)
        filled, spared = held
        chunk = jnp.asarray(self.chunk)[step] + 1
        primary = jnp.asarray(self.level)[step] == 0
        last = self.per_level - 1
        counted = (chunk * self.size < filled) & (chunk <= last)
        spare_next = (spared > 0) & (chunk <= last)
        later = jnp.where(counted, chunk, last)
        within = jnp.where(primary, chunk < k, counted | spare_next)
        at = jnp.where(primary, chunk, step - jnp.asarray(self.chunk)[step] + later)
        return jnp.where(within, at, steps).astype(jnp.int32)

    def chunks(self, level: int) -> int:
        """The steps of a level (the primary one: ceil(n / size))."""
        return int(np.sum(self.level == level))

    def xs(self) -> tuple[Array, Array]:
        """The per-step arrays (level, chunk), as the scan's `xs`."""
        return jnp.asarray(self.level), jnp.asarray(self.chunk)


def primary_chunks(rays: Rays, size: int) -> Rays:
    """The primary rays (n,) as ceil(n / size) chunks of `size` (a leading axis), the last
    padded with inactive rays."""
    k = -(-rays.active.shape[0] // size)
    return jax.tree.map(lambda x: x.reshape(k, size, *x.shape[1:]), pad(rays, k * size))


def step_rays(primary: Rays, level: Array, chunk: Array, buffers: Rays, size: int) -> Rays:
    """The rays (size,) that a step traces: chunk `chunk` of the `primary` chunks at level 0,
    else of the level's buffer in `buffers` (two, a leading axis: level l is in l % 2, the
    level after it fills the other). Their `active` mask is the stored one: at level l > 0,
    set it with `held`."""
    k = primary.active.shape[0]
    own = jax.tree.map(lambda x: x[jnp.minimum(chunk, k - 1)], primary)

    def at(x):  # one dynamic slice of both axes
        zero = jnp.zeros((), jnp.int32)
        corner = (jnp.asarray(level % 2, jnp.int32), _start(chunk, size)) + (zero,) * (x.ndim - 2)
        return jax.lax.dynamic_slice(x, corner, (1, size, *x.shape[2:]))[0]

    kept = jax.tree.map(at, buffers)
    return jax.tree.map(lambda x, y: jnp.where(level == 0, x, y), own, kept)


def _start(chunk: Array, size: int) -> Array:
    return jnp.asarray(chunk * size, jnp.int32)


def held(chunk: Array, size: int, cap: int, filled: Array, spared: Array) -> Bool[Array, " size"]:
    """Which slots of chunk `chunk` of a buffer (cap,) hold a ray, for the counts `filled` and
    `spared` of its level (`slots`; the other slots keep rays of earlier levels)."""
    slot = _start(chunk, size) + jnp.arange(size, dtype=jnp.int32)
    return (slot < filled) | (slot >= cap - spared)


def slots(counted: Array, spare: Array, filled: Array, spared: Array, cap: int, room: int):
    """Where in the next buffer (cap,) each child (m,) of a step goes, and the new counts of
    counted children (`filled`: those past cap are dropped) and of spare ones kept (`spared`).
    The counted from slot `filled` up, the spare from slot cap - 1 - `spared` down, within the
    last `room` slots and above the counted; cap + its index (distinct, out of range: not kept)
    for the others."""
    m = counted.shape[0]
    to_front = filled + jnp.cumsum(counted, dtype=jnp.int32) - 1
    filled = filled + jnp.sum(counted, dtype=jnp.int32)
    to_back = cap - spared - jnp.cumsum(spare, dtype=jnp.int32)
    kept = spare & (to_back >= filled) & (to_back >= cap - room)
    gone = cap + jnp.arange(m, dtype=jnp.int32)
    dest = jnp.where(counted & (to_front < cap), to_front, jnp.where(kept, to_back, gone))
    return dest, filled, spared + jnp.sum(kept, dtype=jnp.int32)


def put(buffers: Rays, level: Array, dest: Int[Array, " m"], children: Rays) -> Rays:
    """The `buffers` with the `children` (m,) of a level-`level` step written to their slots
    `dest` (distinct; out of range: dropped) of the next level's buffer ((level + 1) % 2)."""
    side = (level + 1) % 2
    write = lambda b, c: b.at[side, dest].set(c, mode="drop", unique_indices=True)
    return jax.tree.map(write, buffers, children)


def empty(like: Rays, size: int, *lead: int) -> Rays:
    """A batch of `size` inactive rays shaped like `like`'s (zeros everywhere), with leading
    axes `lead`."""
    return jax.tree.map(lambda x: jnp.zeros((*lead, size, *x.shape[1:]), x.dtype), like)
