"""The ray buffer's size: a default that suffices for most scenes, the rule that runs a compiled
program with it and retries a larger buffer on overflow, remembered by `structure_key`
(`run_with_retry`); under jit and vmap, where nothing can be retried, an overflow raises. The
edge term's crossing buffer and its lattices' ray trees are retried the same way
(`edge_term_with_retry`)."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from ._custom_types import Array
from ._edges import EdgeGradients, crossing_slots
from ._programs import TraceOptions, edge_term_program
from ._scene import Scene
from ._search import Counts
from ._validate import IdentityMemo, frozen, remember


class DenseTreeWarning(UserWarning):
    """Kept for code that filters it: no render warns it (under jit and vmap the default
    buffer is traced, as outside them)."""


# The buffer of a render with `capacity=None`: the primary rays' count a level. A level that
# holds fewer rays skips the chunks it leaves empty (`_buffer.py`), so a larger buffer costs
# memory, little time (docs/speed.md, "Compaction and depth"); a scene that needs more is
# retried larger, and that size remembered.
DEFAULT_CAPACITY = 1.0

# The capacity that an overflowing concrete run of each scene structure grew to, by
# `structure_key`.
needed_capacity: dict[tuple, float] = {}


# The edge term's settings whose buffers an overflowing concrete run of each scene structure and
# `EdgeGradients` grew to, by `structure_key`.
grown_edges: dict[tuple, EdgeGradients] = {}


# a frozen scene's treedef and leaf signatures (10,021 leaves at 1,000 spheres: 26 ms to read)
_signatures = IdentityMemo()


def structure_key(tree, options: TraceOptions, *static) -> tuple:
    """What decides the rays a render spawns, apart from values: the pytree structure (kinds,
    camera size, conventions), leaf shapes, depth, threshold, BVH use and further `static`.
    Features are left out: a traced scene's differ from a concrete one's only in branches whose
    children have weight 0, which never take a slot from a child that counts (`_buffer.py`)."""
    signature = _signatures.get(tree)
    if signature is None:
        leaves, treedef = jax.tree.flatten(tree)
        signature = (treedef, tuple(map(_signature, leaves)))
        _signatures.put(tree, signature, frozen(tree, leaves))  # one flatten, not two
    return (*signature, options.depth, options.threshold, options.accelerate, *static)


def _signature(x) -> tuple:
    """A leaf's shape and dtype (arrays have them; Python numbers are asked through jnp)."""
    try:
        return x.shape, x.dtype
    except AttributeError:
        return jnp.shape(x), jnp.result_type(x)


# A grown buffer: what the overflowing run asked for, with room for parameters that move a few
# rays (a fit), in steps of GRAIN of the primary rays, and at least twice the one that overflowed.
HEADROOM = 1.25
GRAIN = 1 / 64


def _grown(counts: Counts, capacity: float) -> float:
    """The capacity to retry with after a run at `capacity` whose record's `counts` overflowed."""
    fraction = float(counts.needed)
    return max(2.0 * capacity, math.ceil(fraction * HEADROOM / GRAIN) * GRAIN)


OVERFLOW = (
    "ray buffer overflow under a transformation: pass a larger `capacity` (e.g. 2.0), or "
    "render the scene once outside jit (the size it needs is remembered)"
)


def run_with_retry(call, options: TraceOptions, key: tuple | None = None):
    """`call(options) -> (result, counts)` (its search record's `Counts`) with the buffer rule
    of `render`'s `capacity`.

    `options.capacity` None is automatic: `DEFAULT_CAPACITY`, or what an earlier overflow of
    the same structure (`key`) grew it to, so that a second render, or one with other values,
    runs the program the first compiled. Where the count of dropped rays can be read (concrete
    values) an overflow is retried with a buffer that holds what the failed run asked for, at
    least twice as large, and remembered. Under jit or vmap it cannot be read: an overflow
    raises (`eqx.error_if`).
    """
    auto = options.capacity is None
    if auto:
        options = options._replace(capacity=needed_capacity.get(key, DEFAULT_CAPACITY))
    while True:
        result, counts = call(options)
        dropped = counts.dropped
        if isinstance(dropped, jax.core.Tracer):
            return eqx.error_if(result, dropped > 0, OVERFLOW)
        if int(dropped) == 0:
            return result
        options = options._replace(capacity=_grown(counts, options.capacity))
        if auto:
            remember(needed_capacity, key, options.capacity)


def edge_term_with_retry(
    scene: Scene, options: TraceOptions, edges: EdgeGradients, key: tuple
) -> Array:
    """The edge term (height, width, 3) of `scene` (`render`'s, with the frame fixed where the
    frame's term runs); a crossing buffer or a lattice's tree buffer that overflowed is
    retried larger, as the ray buffer is, and remembered under `key`."""
    # under jit/vmap (leaves traced even without gradient) nothing can be retried: an overflow
    # raises; stop_gradient makes eager jax.grad's leaves concrete, where retries work
    traced = any(
        isinstance(jax.lax.stop_gradient(x), jax.core.Tracer) for x in jax.tree.leaves(scene)
    )
    edges = grown_edges.get(key, edges)
    while True:
        term, count, needed = edge_term_program(scene, options, edges, strict=traced)
        if isinstance(count, jax.core.Tracer):
            if not traced:  # a concrete scene closed over by jit: trace it again with the check
                term = edge_term_program(scene, options, edges, strict=True)[0]
            return term
        slots, needed = crossing_slots(scene.camera, edges), float(needed)
        if int(count) <= slots and needed <= edges.trees:
            return term
        if int(count) > slots:
            edges = edges._replace(capacity=2.0 * edges.capacity * int(count) / slots)
        if needed > edges.trees:
            edges = edges._replace(trees=max(2.0 * edges.trees, HEADROOM * needed))
        remember(grown_edges, key, edges)
