"""Keeping XLA:CPU from recomputing an expensive expression inside its consumers.

XLA fuses a producer into each consumer that reads it, and a loop fusion
evaluates the fused expression once per *output element*. When the contact
law (a few hundred operations per pair) feeds a concatenation of six force
and torque components, each pair's force is computed ~18 times over
(docs/performance.md, "Per-kernel profile"). ``lax.optimization_barrier`` does
not stop this on XLA:CPU (it is expanded before fusion), but a computation
called by a ``conditional`` is compiled on its own: its outputs are buffers,
written once, that the consumers read.

:func:`evaluated_once` wraps a function in such a conditional. Its predicate
is a value that is true by construction (an index that is never negative); the
other branch returns NaN in every floating-point output, so that a broken
invariant is caught by the runner's non-finite check instead of passing as
zero forces. Under ``vmap`` a batched predicate would turn the conditional
into a ``select`` of both branches, which gives back the fused program
(correct, without the gain); inside :func:`jaxdem.neighbours.shared_rebuild`
(the context :func:`jaxdem.calibrate.sweep` traces in) the predicate is
therefore reduced over the named batch axes, and the conditional stays one.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from jax import Array


#: below this many elements in the largest argument the conditional is skipped: on a handful of contacts its
#: fixed cost exceeds the recomputation it saves (one sphere on a plane, the Kharaz calibration: a 130-step
#: rollout 0.20 ms fused against 0.26 ms through the conditional, 2026-12-17)
SMALLEST = 256


def _poison(shape: jax.ShapeDtypeStruct) -> Array:
    if jnp.issubdtype(shape.dtype, jnp.inexact):
        return jnp.full(shape.shape, jnp.nan, shape.dtype)
    return jnp.zeros(shape.shape, shape.dtype)


def evaluated_once(fn: Callable, args, nonnegative: Array):
    """``fn(*args)`` as its own XLA computation, so that its outputs are materialised once.

    Args:
      fn: a pure function of the pytree ``args``.
      args: a tuple of its arguments.
      nonnegative: a scalar integer that is ``>= 0`` by construction (e.g. the
        first entry of an index table); XLA cannot prove it, so it keeps the
        conditional.

    With fewer than :data:`SMALLEST` elements in every argument ``fn`` is simply called.
    """
    from . import neighbours  # the batch axes of shared_rebuild, read at trace time

    if max((x.size for x in jax.tree.leaves(args) if hasattr(x, "size")), default=0) < SMALLEST:
        return fn(*args)
    run = lambda a: fn(*a)
    poison = lambda a: jax.tree.map(_poison, jax.eval_shape(run, a))
    holds = ~neighbours._any_in_batch(nonnegative < 0)  # inside shared_rebuild: one predicate for the whole batch
    return jax.lax.cond(holds, run, poison, args)
