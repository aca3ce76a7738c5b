"""Stacking the arrays of many objects inside a program.

XLA:CPU fuses a concatenation of k operands (and a tree of them) into one fusion whose compile
time grows faster than linearly in k: a jitted stack of 1,000 arrays of shape (3,) compiled in
5.6 s, of 3,000 in 125 s. A tree of concatenations of `FAN_IN` operands with each level behind an
optimisation barrier, so that no fusion spans two levels, compiles in about linear time: 0.4 s for
1,000 and 3 to 4 s for 10,000 (one run each on the 2-core machine).
"""

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array

FAN_IN = 32


def stack(xs: Sequence) -> Array:
    """`jnp.stack(xs)` (k, ...) of k arrays of one shape, in a tree of `FAN_IN`-wide
    concatenations (of the arrays as they are, their rows end to end; scalars are stacked),
    each level behind an optimisation barrier. Host values (NumPy, Python numbers) are stacked
    on the host, into one constant."""
    if not any(isinstance(x, jax.Array) for x in xs):
        return jnp.asarray(np.stack(xs))
    shape = jnp.shape(xs[0])
    join = jnp.concatenate if shape else jnp.stack
    parts = [join(xs[i : i + FAN_IN]) for i in range(0, len(xs), FAN_IN)]
    parts = list(jax.lax.optimization_barrier(tuple(parts)))
    while len(parts) > 1:
        parts = [jnp.concatenate(parts[i : i + FAN_IN]) for i in range(0, len(parts), FAN_IN)]
        parts = list(jax.lax.optimization_barrier(tuple(parts)))
    return parts[0].reshape(len(xs), *shape)


def stack_trees(trees: Sequence):
    """The leaves of pytrees of one structure stacked along a new leading axis (`stack`)."""
    return jax.tree.map(lambda *xs: stack(xs), *trees)
