"""The ray buffer between levels, as both the search and the replay walk it.

Every level's rays are cut into *chunks* of `size` rays, one step per chunk: ceil(n / size) for
the n primary rays (`primary_chunks`), then, for each later level, `per_level` chunks of
counted rays and one of spare rays (weight 0: a traced coefficient that is 0), on the buffer
the level before filled (`Schedule`). The search's `lax.while_loop` visits only the steps whose
chunk holds rays (`Schedule.next_step`); the replay's `lax.scan` takes every step and skips the
empty ones (`lax.cond`). So the work follows the rays that exist, and whatever the capacity,
every step is the same program.

A step writes its children into the next level's buffer at their `slots`: the counted ones in
order from the front of the `per_level x size` counted slots, the spare ones from the back of
the spare chunk down, so that spare rays never take a slot from a ray that counts. Each of the
two runs is written as one window of slots (`put`), the counted one into the `counted` array
and the spare one into the `spare` array (`Buffers`): one window an array a step, which XLA
writes in place. In the replay a step that has traced its chunk sets the chunk's tangents to 0
(`spent`), so that a write's tangent is an addition (`put_kept`), whose transpose reads a
window of the buffers' cotangents and writes none.
"""

import functools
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

# A level's counted rays are cut into at most MAX_CHUNKS chunks of at least MIN_CHUNK rays: fine
# enough that a level a quarter full costs about a quarter of a full one, coarse enough that
# each step amortises its fixed cost.
MAX_CHUNKS = 16
MIN_CHUNK = 8192


def check_ray_count(n: int, what: str) -> None:
    """ValueError, before anything is traced, when `what` asks for more rays than `MAX_RAYS`."""
    if n > MAX_RAYS:
        raise ValueError(
            f"{what} is {n:,} rays, more than the {MAX_RAYS:,} that the ray buffers index"
        )


class Schedule(NamedTuple):
    """The steps of the levels' scan for n primary rays, with `per_level` chunks of `size`
    counted rays and one spare chunk a level after the primary one: per step, its `level` and
    the `chunk` of that level's rays it traces (int arrays (steps,); chunk `per_level` is the
    spare one)."""

    size: int
    per_level: int
    level: np.ndarray
    chunk: np.ndarray

    @property
    def slots(self) -> int:
        """The counted rays a level holds."""
        return self.per_level * self.size

    @classmethod
    def of(cls, n: int, cap: int, depth: int) -> "Schedule":
        """The schedule for at least `cap` counted slots (rounded up to whole chunks)."""
        per_level = min(MAX_CHUNKS, math.ceil(cap / MIN_CHUNK))
        return cls.of_chunks(n, math.ceil(cap / per_level), per_level, depth)

    @classmethod
    def of_chunks(cls, n: int, size: int, per_level: int, depth: int) -> "Schedule":
        """The schedule for chunks of `size` rays, `per_level` counted ones a level after the
        primary one."""
        counts = [math.ceil(n / size)] + [per_level + 1] * depth
        level = np.repeat(np.arange(depth + 1), counts)
        chunk = np.concatenate([np.arange(c) for c in counts])
        return cls(size, per_level, level, chunk)

    def level_start(self, level: Array, held: tuple[Array, Array]) -> Array:
        """The first step of `level` that holds a ray, for its counts `held` (filled, spared),
        or the number of steps (none: the search ends)."""
        steps = len(self.level)
        filled, spared = held
        first = self.chunks(0) + (level - 1) * (self.per_level + 1)  # a level > 0's chunk 0
        start = jnp.where(filled > 0, first, first + self.per_level)
        empty = (filled <= 0) & (spared <= 0)
        return jnp.where(empty | (level > self.level[-1]), steps, start).astype(jnp.int32)

    def next_step(self, step: Array, held: tuple[Array, Array]) -> Array:
        """The step after `step` within its level that holds a ray, for the level's counts
        `held` (filled, spared), or the number of steps where the level has no more."""
        steps, k = len(self.level), self.chunks(0)
        filled, spared = held
        chunk = jnp.asarray(self.chunk)[step] + 1
        primary = jnp.asarray(self.level)[step] == 0
        counted = (chunk * self.size < filled) & (chunk < self.per_level)
        spare_next = (spared > 0) & (chunk <= self.per_level)
        later = jnp.where(counted, chunk, self.per_level)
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


class Buffers(NamedTuple):
    """Two levels' rays (each array a leading axis of 2: level l is in l % 2, the level after
    it fills the other): `counted`, the counted slots and two chunks of room that `put`'s
    windows may reach into; `spare`, a chunk of such room and the spare chunk."""

    counted: Rays
    spare: Rays


def step_rays(primary: Rays, plan: Schedule, level: Array, chunk: Array, buffers: Buffers) -> Rays:
    """The rays (size,) that a step traces: chunk `chunk` of the `primary` chunks at level 0,
    else of the level's `buffers` (chunk `per_level`: the spare one). Their `active` mask is
    the stored one: at level l > 0, set it with `held`. Read them at the end of the step
    before, after its `put`: a read of the buffers before a write to them makes XLA copy them
    for the reader."""
    k = primary.active.shape[0]
    own = jax.tree.map(lambda x: x[jnp.minimum(chunk, k - 1)], primary)
    side = jnp.asarray(level % 2, jnp.int32)
    chunk = jnp.asarray(chunk, jnp.int32)

    def at(start):  # one dynamic slice of both axes
        def read(x):
            window = (1, plan.size, *x.shape[2:])
            return jax.lax.dynamic_slice(x, _corner(side, start, x), window)[0]

        return read

    counted = jax.tree.map(at(jnp.minimum(chunk, plan.per_level) * plan.size), buffers.counted)
    spare = jax.tree.map(at(jnp.int32(plan.size)), buffers.spare)
    kept = jax.tree.map(lambda x, y: jnp.where(chunk < plan.per_level, x, y), counted, spare)
    return jax.tree.map(lambda x, y: jnp.where(level == 0, x, y), own, kept)


def held(plan: Schedule, chunk: Array, filled: Array, spared: Array) -> Bool[Array, " size"]:
    """Which slots of chunk `chunk` of a level's buffer hold a ray, for the level's counts
    `filled` and `spared` (`slots`; the other slots keep rays of earlier levels)."""
    j = jnp.arange(plan.size, dtype=jnp.int32)
    spare = jnp.asarray(chunk) >= plan.per_level
    return jnp.where(spare, j >= plan.size - spared, chunk * plan.size + j < filled)


class Placement(NamedTuple):
    """Where a step's children (m,) go in the next level's buffer (`slots`, `put`): gathered
    in `order` (m,), the counted ones first and the spare ones last in reverse, then written
    as two windows, the whole order from the counted slot `low` up and its last chunk ending at
    the slot `high` of the `spare` array (each also covers free slots, which get any child).
    `fronts`: how many counted children it keeps (the first window's first slots); `backs`: how
    many spare ones (the last chunk's last slots)."""

    order: Int[Array, " m"]
    low: Int[Array, ""]
    high: Int[Array, ""]
    fronts: Int[Array, ""]
    backs: Int[Array, ""]

    @classmethod
    def nowhere(cls, plan: Schedule, m: int, *lead: int) -> "Placement":
        """The placement of a step that keeps no child (windows in the room past the counted
        slots and before the spare chunk), with leading axes `lead`."""
        full = lambda x, *shape: jnp.full((*lead, *shape), x, jnp.int32)
        order = jnp.broadcast_to(jnp.arange(m, dtype=jnp.int32), (*lead, m))
        return cls(order, full(plan.slots), full(plan.size - 1), full(0), full(0))


def slots(counted: Array, spare: Array, filled: Array, spared: Array, plan: Schedule):
    """Where in the next level's buffer the children (m,) of a step go (a `Placement`), and the
    new counts of counted children (`filled`: those past the counted slots are dropped) and of
    spare ones kept (`spared`): the counted from slot `filled` up, the spare ones from the
    back of the spare chunk down, while there is room."""
    m, cap = counted.shape[0], plan.slots
    rank = lambda x: jnp.cumsum(x, dtype=jnp.int32) - 1
    front = counted & (filled + rank(counted) < cap)
    to_back = plan.size - 1 - spared - rank(spare)
    back = spare & (to_back >= 0)
    gone = ~front & ~back
    n_front = jnp.sum(front, dtype=jnp.int32)
    at = jnp.where(front, rank(front), jnp.where(back, m - 1 - rank(back), n_front + rank(gone)))
    order = jnp.zeros(m, jnp.int32).at[at].set(jnp.arange(m, dtype=jnp.int32), unique_indices=True)
    high = 2 * plan.size - 1 - spared  # in the `spare` array, whose spare chunk is its second
    n_back = jnp.sum(back, dtype=jnp.int32)
    placement = Placement(order, jnp.minimum(filled, cap), high, n_front, n_back)
    filled = filled + jnp.sum(counted, dtype=jnp.int32)
    return placement, filled, spared + n_back


def put(buffers: Buffers, plan: Schedule, level: Array, placement: Placement, children: Rays):
    """The `buffers` (`empty_buffers`) with the `children` (m,) of a level-`level` step written
    where `slots` placed them in the next level's buffers ((level + 1) % 2): a window of each
    array written in place (a scatter to the slots would make XLA copy the buffers every step)."""
    side = jnp.asarray((level + 1) % 2, jnp.int32)
    size = plan.size  # at most a chunk of spare children: the order's last `size`
    ordered = jax.tree.map(lambda c: c[placement.order][None], children)

    def window(start, last=None):
        def write(b, c):
            c = c if last is None else c[:, c.shape[1] - last :]
            return jax.lax.dynamic_update_slice(b, c, _corner(side, start, b))

        return write

    counted = jax.tree.map(window(placement.low), buffers.counted, ordered)
    spare = jax.tree.map(window(placement.high + 1 - size, size), buffers.spare, ordered)
    return Buffers(counted, spare)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def put_kept(
    buffers: Buffers,
    plan: Schedule,
    level: Array,
    placement: Placement,
    children: Rays,
    keeps: Bool[Array, ""],
) -> Buffers:
    """`put` of the `children` (m,) for the replay: the same writes, whose tangents are *added*
    to the buffers' for the kept children only (`Placement.fronts`, `backs`; `keeps`: whether
    the step keeps any: if not, no tangent is gathered). Where the slots' tangents are 0, which
    `spent` makes them, that is the writes' tangent; and its transpose only reads a window of
    the buffers' cotangents, where an overwrite's reads and zeroes it (for which XLA copies the
    buffers' cotangents every step)."""
    return put(buffers, plan, level, placement, children)


@put_kept.defjvp
def _put_kept_jvp(plan, primals, tangents):
    buffers, level, placement, children, keeps = primals
    d_buffers, _, _, d_children, _ = tangents
    m, size = placement.order.shape[0], plan.size

    def windows(d_c):  # the kept children's tangents in the two windows, (m, ...), (size, ...)
        d_c = d_c[placement.order]
        mask = lambda kept: kept.reshape(-1, *(1,) * (d_c.ndim - 1))
        front = jnp.where(mask(jnp.arange(m) < placement.fronts), d_c, 0)
        return front, jnp.where(mask(jnp.arange(size) >= size - placement.backs), d_c[-size:], 0)

    none_kept = lambda d_c: (jnp.zeros_like(d_c), jnp.zeros_like(d_c[-size:]))
    # one `cond` for all float leaves, checkpointed: the backward pass recomputes the masks from
    # the placement's integers rather than storing them
    per_leaf = lambda keeps, xs: jax.lax.cond(
        keeps, lambda: [windows(x) for x in xs], lambda: [none_kept(x) for x in xs]
    )
    front, back = _floats_jointly(lambda xs: jax.checkpoint(per_leaf)(keeps, xs), d_children, 2)
    side = jnp.asarray((level + 1) % 2, jnp.int32)

    def added(start):
        # XLA rewrites the sum with a window of zeros elsewhere into an add in place (its
        # transpose: a read of the window)
        def add(d_b, window):
            zeros = jnp.zeros(d_b.shape, d_b.dtype)
            return d_b + jax.lax.dynamic_update_slice(
                zeros, window[None], _corner(side, start, d_b)
            )

        return add

    counted = _floats(added(placement.low), d_buffers.counted, front)
    spare = _floats(added(placement.high + 1 - size), d_buffers.spare, back)
    return put(buffers, plan, level, placement, children), Buffers(counted, spare)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def spent(buffers: Buffers, plan: Schedule, level: Array, chunk: Array) -> Buffers:
    """The `buffers` as they are, for the replay, once step (`level`, `chunk`) has traced its
    chunk; their tangents come out with that chunk's set to 0. A level's chunk is read once,
    by its step, and its slots are written again only by the level after next (`put_kept`); a
    slot that a later step reads unwritten holds no ray, whose tangent nothing depends on.
    Called after the step's `put_kept` and before the next step's read, it is in the chain of
    writes in both directions of differentiation (a write beside a read of the same array
    would make XLA copy the array)."""
    return buffers


@spent.defjvp
def _spent_jvp(plan, primals, tangents):
    buffers, level, chunk = primals
    d_buffers = tangents[0]
    side = jnp.asarray(level % 2, jnp.int32)
    later = level > 0
    # the chunk traced, else a chunk of room, where no tangent is added (`put_kept`)
    counted_at = jnp.where(later & (chunk < plan.per_level), chunk * plan.size, plan.slots)
    spare_at = jnp.where(later & (chunk >= plan.per_level), plan.size, 0)

    def zeroed(start):
        def zero(d_b):
            zeros = jnp.zeros((1, plan.size, *d_b.shape[2:]), d_b.dtype)
            return jax.lax.dynamic_update_slice(d_b, zeros, _corner(side, start, d_b))

        return zero

    consumed = Buffers(
        _floats(zeroed(counted_at), d_buffers.counted), _floats(zeroed(spare_at), d_buffers.spare)
    )
    return buffers, consumed


def _corner(side: Array, start: Array, x: Array) -> tuple:
    """The start of a window of the buffer array `x` (2, slots, ...): its `side`, the slot
    `start`, 0 along the rest."""
    zero = jnp.zeros((), jnp.int32)
    return (side, jnp.asarray(start, jnp.int32)) + (zero,) * (x.ndim - 2)


def _floats(fn, *trees):
    """`fn` over the leaves of `trees` whose tangents are floats; float0 ones as they are."""
    return jax.tree.map(lambda x, *y: x if x.dtype == jax.dtypes.float0 else fn(x, *y), *trees)


def _floats_jointly(fn, tree, outputs: int) -> list:
    """`fn` once over the list of `tree`'s float leaves, giving a tuple of `outputs` values for
    each: as many trees like `tree`, its float0 leaves as they are."""
    leaves, treedef = jax.tree.flatten(tree)
    floats = [i for i, x in enumerate(leaves) if x.dtype != jax.dtypes.float0]
    results = [list(leaves) for _ in range(outputs)]
    for i, values in zip(floats, fn([leaves[i] for i in floats])):
        for result, value in zip(results, values):
            result[i] = value
    return [jax.tree.unflatten(treedef, result) for result in results]


def empty(like: Rays, size: int, *lead: int) -> Rays:
    """A batch of `size` inactive rays shaped like `like`'s (zeros everywhere), with leading
    axes `lead`."""
    return jax.tree.map(lambda x: jnp.zeros((*lead, size, *x.shape[1:]), x.dtype), like)


def empty_buffers(like: Rays, plan: Schedule) -> Buffers:
    """The two levels' `Buffers` of a schedule, of inactive rays shaped like `like`'s."""
    return Buffers(empty(like, plan.slots + 2 * plan.size, 2), empty(like, 2 * plan.size, 2))
