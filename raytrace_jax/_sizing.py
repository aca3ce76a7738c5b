"""The ray buffer's size: what the first concrete render of each scene structure needed,
remembered by `structure_key`, and the rule that runs a compiled program with it, retrying a
larger buffer on overflow (`run_with_retry`), or, under jit and vmap where nothing can be
retried, the remembered size or the dense tree. The edge term's crossing buffer is retried
the same way (`edge_term_with_retry`)."""

import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp

from ._custom_types import Array
from ._edges import EdgeGradients, crossing_slots
from ._level import buffer_size
from ._programs import TraceOptions, edge_term_program
from ._scene import Scene
from ._search import Record
from ._validate import IdentityMemo, frozen


class DenseTreeWarning(UserWarning):
    """A render under jit or vmap fell back to the dense tree (see `run_with_retry`)."""


DENSE_WARNING = (
    "render under jit/vmap before any render of this scene structure outside them: the ray "
    "buffer cannot be sized, so the dense tree is traced (it never overflows, but ran 15x "
    "slower in 23x the memory on the showcase at 512x512). Render the scene once outside jit first (the "
    "buffer it needs is remembered; re-jit afterwards, as a jitted function keeps what it "
    "traced), or pass `capacity=`."
)

# The capacity that the last concrete run of each scene structure needed, by `structure_key`.
needed_capacity: dict[tuple, float] = {}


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


# The remembered capacity: what the last concrete run needed, with room for parameters that move a
# few rays (a fit), in steps of GRAIN of the primary rays (a few distinct programs per structure).
HEADROOM = 1.25
GRAIN = 1 / 64


def _sufficient(record: Record, depth: int) -> float:
    """The capacity a structure is remembered with after a run that produced `record` (of
    `depth` levels): `HEADROOM` times what it needed, c, or 1/floor(1/c) where that traces fewer
    slots in all. Each step traces a buffer, and the primary level takes ceil(1/c) steps, the
    last part empty, at c, or floor(1/c) full ones at 1/floor(1/c) (`_buffer.py`)."""
    fraction = float(jnp.max(record.needed)) / record.size
    c = max(GRAIN, math.ceil(fraction * HEADROOM / GRAIN) * GRAIN)
    if c >= 1:
        return c
    n = record.size

    def slots(capacity):  # (primary steps + depth) x the buffer
        cap = buffer_size(capacity, n)
        return (-(-n // cap) + depth) * cap

    return min((c, 1 / math.floor(1 / c)), key=slots)


def run_with_retry(call, options: TraceOptions, key: tuple | None = None):
    """`call(options) -> (result, record)` with the buffer rule of `render`'s `capacity`.

    `options.capacity` None is automatic: the first concrete run of a structure (`key`) searches
    with capacity 1.0 and remembers `HEADROOM` times what its largest level needed; later runs
    use that (a second compile, not a second search in the first call: the first render is what
    a command-line user waits for). Different buffer sizes compile to different programs, whose
    images may differ in the last bit. Where the count of dropped rays can be read (concrete
    values) an overflow is retried with a buffer that holds what the failed run asked for, at
    least twice as large, and remembered. Under jit or vmap it cannot be read:
    the remembered capacity is used when there is one, else the dense tree (`capacity=inf`),
    which holds every ray of any scene; a capacity that overflows there raises (`eqx.error_if`).
    """
    auto = options.capacity is None
    if auto:
        options = options._replace(capacity=needed_capacity.get(key, 1.0))
    grown = False
    while True:
        result, record = call(options)
        dropped = jnp.max(record.dropped)
        if isinstance(dropped, jax.core.Tracer):
            if auto and key not in needed_capacity and options.depth > 0:
                warnings.warn(DENSE_WARNING, DenseTreeWarning, stacklevel=4)
                return call(options._replace(capacity=math.inf))[0]
            return eqx.error_if(
                result,
                dropped > 0,
                "ray buffer overflow under a transformation: pass a larger `capacity`, or "
                "capacity=math.inf (the dense tree, which never overflows)",
            )
        if int(dropped) > 0:
            grown = True
            options = options._replace(
                capacity=max(2.0 * options.capacity, _sufficient(record, options.depth))
            )
            continue
        if auto:
            if key not in needed_capacity:  # the first run of this structure sizes its buffer
                if len(needed_capacity) > 256:  # many structures (a sweep over sizes): start afresh
                    needed_capacity.clear()
                needed_capacity[key] = _sufficient(record, options.depth)
            elif grown:
                needed_capacity[key] = options.capacity
        return result


def edge_term_with_retry(scene: Scene, options: TraceOptions, edges: EdgeGradients) -> Array:
    """The edge term (height, width, 3) of `scene` (`render`'s, with the frame fixed where the
    frame's term runs); a crossing buffer that overflowed is retried larger, as the ray buffer
    is."""
    # under jit/vmap (leaves traced even without gradient) nothing can be retried: an overflow
    # raises; stop_gradient makes eager jax.grad's leaves concrete, where retries work
    traced = any(
        isinstance(jax.lax.stop_gradient(x), jax.core.Tracer) for x in jax.tree.leaves(scene)
    )
    while True:
        term, count = edge_term_program(scene, options, edges, strict=traced)
        if isinstance(count, jax.core.Tracer):
            if not traced:  # a concrete scene closed over by jit: trace it again with the check
                term = edge_term_program(scene, options, edges, strict=True)[0]
            return term
        slots = crossing_slots(scene.camera, edges)
        if int(count) <= slots:
            return term
        edges = edges._replace(capacity=2.0 * edges.capacity * int(count) / slots)
