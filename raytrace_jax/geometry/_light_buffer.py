"""The light buffer (Haines and Greenberg 1986): a cube of direction cells about a point, each
listing the items whose box it may see, for a *pencil* of rays, rays that all pass through that
point (the primary rays of a pinhole camera; the shadow rays towards a point light). A ray of the
pencil then tests the items of its cell (and the few items too wide for the cells) instead of
every item: a search without gradients, equal in result to testing every item, since the boxes
are conservative.

A direction e lies on the cube face (a, s) of its largest component e_a (sign s), at face
coordinates (u, v) = (e_b, e_c) / |e_a| in [-1, 1]^2, b < c the other axes; each face is cut into
R x R cells uniform in (u, v), at a few levels of R. A box is listed in the cells its direction
cone may cover, on at most one face per axis (an item seen on both faces of an axis is wide).
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Bool, Float, Int
from .._math import safe_div

INF = float("inf")
# cells along a face's side, finest first: a cell about 1.4, 5.6 and 22 degrees wide
RESOLUTIONS = (64, 16, 4)
PACKED_KEYS = 2**31  # (cell, item) pairs sorted as one int32 key while they fit in one
SPAN = 4  # an item is listed in at most SPAN x SPAN cells of a face, at the finest level it fits


class Pencil(NamedTuple):
    """Rays (n,) through `point` (3,): they leave it (`ends=False`: a camera's primary rays) or
    end there (`ends=True`: shadow rays towards a point light), passing within `slack` of it
    (the shadow rays' origin offset). `holds` (), or a bool where known when tracing: whether
    they do at all (else the buffer is not used); `members` (n,): the rays that count (the
    others' results are never read); `buffers`: the light buffers about `point` by group kind,
    where built once for several batches of rays (else each search builds its own)."""

    point: Float[Array, " 3"]
    holds: Bool[Array, ""] | bool
    slack: Array | float
    members: Bool[Array, " n"] | None
    ends: bool
    buffers: dict | None = None


class LightBuffer(eqx.Module):
    """The cells' item lists, the cells of every level numbered one after the other: `items`
    (pairs,) sorted by cell, increasing within a cell, the first index of each cell's list
    `start` (cells + 1,), and the `wide` items (k,: their indices first, then k), too wide for
    the coarsest cells, with their number `n_wide` (), which every ray tests."""

    items: Int[Array, " pairs"]
    start: Int[Array, " cells1"]
    wide: Int[Array, " k"]
    n_wide: Int[Array, ""]
    resolutions: tuple[int, ...] = eqx.field(static=True)


def _ratio_range(u0, u1, w0, w1):
    """The range of u / w over the box [u0, u1] x [w0, w1] where w > 0 (w1 > 0 assumed; -inf or
    inf where the box reaches w = 0 on that side)."""
    w_lo = jnp.maximum(w0, 0.0)
    lo = jnp.where(u0 >= 0, safe_div(u0, w1), safe_div(u0, w_lo, -INF))
    hi = jnp.where(u1 <= 0, safe_div(u1, w1), safe_div(u1, w_lo, INF))
    return lo, hi


def _cell_index(r: Array, resolution: Array | int) -> Array:
    """The cell column (or row) of face coordinates r in [-1, 1] (`resolution` broadcasts)."""
    i = jnp.floor((jnp.clip(r, -1.0, 1.0) + 1.0) * (jnp.asarray(resolution, r.dtype) / 2))
    return jnp.clip(i, 0, resolution - 1).astype(jnp.int32)


# the six faces (axis a, sign s), numbered 2a + (s < 0), and the axes (a, b, c) of each, b < c
_AXES = np.array([[a, *(x for x in range(3) if x != a)] for a in range(3) for _ in (0, 1)])
_SIGNS = np.array([1.0, -1.0] * 3)


def _face_rects(rel_lo, rel_hi, resolutions: Array):
    """The cell rectangles (i0, i1, j0, j1: each (levels, 6, k)) of boxes (k, 3), relative to
    the point, on each face at each level of `resolutions` (levels, 1, 1), and whether a box
    meets each face at all (6, k)."""
    lo, hi = rel_lo.T[_AXES.T], rel_hi.T[_AXES.T]  # (3, 6, k): a, b, c per face
    signs = jnp.asarray(_SIGNS, lo.dtype)[:, None]
    w = signs * lo[0], signs * hi[0]
    w0, w1 = jnp.minimum(*w), jnp.maximum(*w)
    u_lo, u_hi = _ratio_range(lo[1], hi[1], w0, w1)
    v_lo, v_hi = _ratio_range(lo[2], hi[2], w0, w1)
    meets = (w1 > 0) & (u_lo <= 1) & (u_hi >= -1) & (v_lo <= 1) & (v_hi >= -1)
    rect = tuple(_cell_index(r, resolutions) for r in (u_lo, u_hi, v_lo, v_hi))
    return rect, meets


def light_buffer(
    point: Array,
    lo: Array,
    hi: Array,
    slack: Array | float = 0.0,
    resolutions: tuple[int, ...] = RESOLUTIONS,
    span: int = SPAN,
) -> LightBuffer:
    """The light buffer of the boxes (lo, hi) (k, 3) about `point` (3,), each box widened by
    `slack` and a few ulps of the coordinates (directions and hit points are rounded); each box
    listed at the finest level of `resolutions` where it spans at most `span` cells a side.
    Every level, axis and face at once: arrays (levels, axes, k, ...)."""
    k, levels = lo.shape[0], len(resolutions)
    ulps = (
        8
        * jnp.finfo(lo.dtype).eps
        * (jnp.max(jnp.abs(point)) + jnp.maximum(jnp.abs(lo), jnp.abs(hi)))
    )
    rel_lo, rel_hi = lo - point - slack - ulps, hi - point + slack + ulps
    res = jnp.array(resolutions, jnp.int32)[:, None, None]
    rects, meets = _face_rects(rel_lo, rel_hi, res)
    # per axis, the face of its sign that the box meets (the positive one where it meets both)
    meets_pos, meets_neg = meets[0::2], meets[1::2]  # (3, k)
    face = jnp.where(meets_pos, 2 * jnp.arange(3)[:, None], 2 * jnp.arange(3)[:, None] + 1)
    i0, i1, j0, j1 = (jnp.where(meets_pos, r[:, 0::2], r[:, 1::2]) for r in rects)
    meets = meets_pos | meets_neg
    too_wide = (i1 - i0 >= span) | (j1 - j0 >= span)  # (levels, 3, k)
    wide = jnp.any((meets_pos & meets_neg) | (meets & too_wide), axis=1)  # (levels, k)
    # the finest level where the box is not wide, else `levels` (listed nowhere: a wide item)
    level = jnp.where(jnp.all(wide, axis=0), levels, jnp.argmin(wide, axis=0))
    steps = jnp.arange(span, dtype=jnp.int32)
    grid = lambda x: x[..., None, None]  # (levels, 3, k) -> (levels, 3, k, 1, 1)
    i, j = grid(i0) + steps[:, None], grid(j0) + steps[None, :]
    listed = grid(meets) & (i <= grid(i1)) & (j <= grid(j1))
    offset = jnp.cumsum(jnp.array([0] + [6 * r**2 for r in resolutions[:-1]]))
    cell = grid(offset[:, None, None]) + (grid(face) * grid(res) + i) * grid(res) + j
    cells = jnp.where(listed, cell, -1)  # (levels, 3, k, span, span)
    on_level = level[None, None, :, None, None] == jnp.arange(levels)[:, None, None, None, None]
    chosen = jnp.sum(jnp.where(on_level, cells, 0), axis=0)  # (3, k, span, span): item-major
    n_cells = sum(6 * r**2 for r in resolutions)
    unlisted = (chosen < 0) | (level == levels)[None, :, None, None]
    chosen = jnp.where(unlisted, n_cells, chosen).reshape(-1)
    items = jnp.broadcast_to(
        jnp.arange(k, dtype=jnp.int32)[None, :, None, None], (3, k, span, span)
    )
    items = items.reshape(-1)
    if (n_cells + 1) * (k + 1) < PACKED_KEYS:  # one int32 key: sorts 7x faster on XLA:CPU than two
        key = jnp.sort(chosen * (k + 1) + items)
        chosen, items = key // (k + 1), (key % (k + 1)).astype(jnp.int32)
    else:
        chosen, items = jax.lax.sort((chosen, items), num_keys=1, is_stable=True)
    start = jnp.searchsorted(chosen, jnp.arange(n_cells + 1), side="left").astype(jnp.int32)
    wide = level == levels
    (wide_items,) = jnp.nonzero(wide, size=k, fill_value=k)
    return LightBuffer(items, start, wide_items.astype(jnp.int32), jnp.sum(wide), resolutions)


def cell_of(e: Array, resolution: int) -> Int[Array, " n"]:
    """The cell (n,) of each direction e (n, 3) (not necessarily unit; 0 gives some cell)."""
    axis = jnp.argmax(jnp.abs(e), axis=1)
    major = jnp.take_along_axis(e, axis[:, None], 1)[:, 0]
    b = jnp.where(axis == 0, 1, 0)
    c = jnp.where(axis == 2, 1, 2)
    u = safe_div(jnp.take_along_axis(e, b[:, None], 1)[:, 0], jnp.abs(major))
    v = safe_div(jnp.take_along_axis(e, c[:, None], 1)[:, 0], jnp.abs(major))
    face = 2 * axis + (major < 0)
    return ((face * resolution + _cell_index(u, resolution)) * resolution) + _cell_index(
        v, resolution
    )


def candidates_of(buffer: LightBuffer, e: Array, members: Array | None):
    """Per ray of directions e (n, 3): its cell's first list position and count at each level
    (levels, n), and the most candidates (its cells' and the wide ones) any member ray has ()."""
    cells, offset = [], 0
    for resolution in buffer.resolutions:
        cells.append(offset + cell_of(e, resolution))
        offset += 6 * resolution**2
    cell = jnp.stack(cells)
    first, count = buffer.start[cell], buffer.start[cell + 1] - buffer.start[cell]
    total = jnp.sum(count, axis=0)
    total = total if members is None else jnp.where(members, total, 0)
    return first, count, jnp.max(total) + buffer.n_wide


def candidate(buffer: LightBuffer, first: Array, count: Array, slot: Array, k: int) -> Array:
    """The item (n, c) in candidate `slot` (n, c) of each ray: its cells' lists, level by level,
    then the wide items, then k (none)."""
    item = jnp.full(slot.shape, k, jnp.int32)
    for f, c in zip(first, count):
        here = (slot >= 0) & (slot < c[:, None])
        listed = buffer.items[jnp.clip(f[:, None] + slot, 0, buffer.items.shape[0] - 1)]
        item = jnp.where(here, listed, item)
        slot = slot - c[:, None]
    wide = buffer.wide[jnp.clip(slot, 0, k - 1)]
    return jnp.where((slot >= 0) & (slot < buffer.n_wide), wide, item)
