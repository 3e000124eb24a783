"""Rollouts for gradients: checkpointed, optionally truncated (windowed) backpropagation.

A recorded output y_r (a stress at a strain level, a rebound velocity ...)
of a rollout x_{k+1} = Phi(x_k, theta) has the exact derivative

    dy_r/dtheta = sum_{k < r} (prod_{l=k+1}^{r-1} dPhi/dx |_l) dPhi/dtheta |_k ,

whose products of tangent maps grow exponentially in a dense, chaotic packing
(contact rearrangements: NOTES.md measured |dL/dlog E| ~ 1e24 after 2,000
steps of a 300-sphere oedometer test). **Windowed (truncated)
backpropagation** cuts the products after W steps: the carried state is
passed through ``stop_gradient`` at the start of every window, so

    dy_r/dtheta ~ sum_{k in window(r)} (prod_{l=k+1}^{r-1} dPhi/dx |_l) dPhi/dtheta |_k ,

the sensitivity of the output to the parameters *within* its own window
(Williams & Peng 1990, "truncated BPTT"). It is exact for W >= n_steps, and
it is the right quantity for a quasi-static test, in which the state at the
start of a window is (statistically) what any parameter set produces at that
strain: what the window sees is the local constitutive response. Each block
of ``record_every`` steps is wrapped in ``jax.checkpoint``, so reverse-mode
memory grows with n_steps / record_every (plus one block), not with n_steps.

The same truncation applies to forward mode (``jax.jvp`` / ``jax.jacfwd``):
the tangent is zeroed at every window start.

References:
  R. J. Williams, J. Peng (1990) Neural Computation 2(4):490-501.
  A. Griewank, A. Walther (2000) ACM TOMS 26(1):19-45 (checkpointing).
  O'Sullivan (2011) §11.3.1 (calibration of DEM parameters).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import numpy as np


def _check_lengths(n_steps: int, record_every: int, window: int | None) -> int:
    if record_every <= 0:
        raise ValueError(f"record_every must be > 0; got {record_every}")
    if n_steps <= 0 or n_steps % record_every:
        raise ValueError(f"n_steps ({n_steps}) must be a positive multiple of record_every ({record_every})")
    if window is None:
        return n_steps
    if window <= 0 or window % record_every or n_steps % window:
        raise ValueError(
            f"window ({window}) must be a positive multiple of record_every ({record_every}) that divides n_steps ({n_steps})"
        )
    return window


def windowed_scan(
    step: Callable[[Any], Any],
    carry: Any,
    n_steps: int,
    record_every: int = 1,
    observe: Callable[[Any], Any] | None = None,
    window: int | None = None,
    checkpoint: bool = True,
) -> tuple[Any, Any]:
    """``n_steps`` applications of ``step`` in ``lax.scan``, recording ``observe(carry)`` every ``record_every`` steps.

    Args:
      step: pure ``carry -> carry`` (close over the parameters you differentiate).
      carry: initial carry (any pytree).
      n_steps: a multiple of ``record_every`` (and of ``window``).
      record_every: steps per record; each such block is one ``jax.checkpoint``.
      observe: ``carry -> pytree`` recorded after each block (default: nothing).
      window: truncation length W in steps (a multiple of ``record_every``):
        ``stop_gradient`` on the carry every W steps. ``None``: exact
        (full) backpropagation.
      checkpoint: wrap each block of ``record_every`` steps in ``jax.checkpoint``.
    Returns:
      The final carry and the records (leading axis n_steps // record_every).
    """
    w = _check_lengths(n_steps, record_every, window)
    observe = observe or (lambda c: ())

    def block(c):
        return jax.lax.scan(lambda s, _: (step(s), None), c, None, length=record_every)[0]

    if checkpoint:
        block = jax.checkpoint(block)

    def one_record(c, _):
        c = block(c)
        return c, observe(c)

    def one_window(c, _):
        if window is not None:
            c = jax.lax.stop_gradient(c)
        return jax.lax.scan(one_record, c, None, length=w // record_every)

    carry, records = jax.lax.scan(one_window, carry, None, length=n_steps // w)
    return carry, jax.tree.map(lambda r: r.reshape((-1,) + r.shape[2:]), records)


def central_difference(fn: Callable[[Any], Any], x, h: float, direction=None):
    """(fn(x + h d) - fn(x - h d)) / (2 h): the directional derivative along ``d`` (default: each unit vector of a 1D x).

    Returns an array with the shape of ``fn(x)`` (one direction) or with a
    trailing axis over the components of ``x`` (no direction given).
    """
    x = np.asarray(x, dtype=float)
    if direction is not None:
        d = np.asarray(direction, dtype=float)
        return (np.asarray(fn(x + h * d)) - np.asarray(fn(x - h * d))) / (2 * h)
    cols = [central_difference(fn, x, h, e) for e in np.eye(x.size).reshape((x.size,) + x.shape)]
    return np.stack(cols, axis=-1)


def gradient_check(fn: Callable[[Any], Any], x, h: float = 1e-6) -> dict:
    """Compare ``jax.grad(fn)`` (scalar fn) with central finite differences at step ``h`` (relative to |x|).

    Returns ``{"grad", "fd", "relative_error"}`` (error = |g - fd| / max(|fd|, tiny), per component).
    """
    x = np.asarray(x, dtype=float)
    g = np.asarray(jax.grad(lambda v: fn(v))(jax.numpy.asarray(x)))
    step = h * np.maximum(np.abs(x), 1.0) if x.ndim else h * max(abs(float(x)), 1.0)
    if x.ndim == 0:
        fd = (float(fn(x + step)) - float(fn(x - step))) / (2 * step)
    else:
        fd = np.array([(float(fn(x + s * e)) - float(fn(x - s * e))) / (2 * s) for s, e in zip(step, np.eye(x.size))])
    err = np.abs(g - fd) / np.maximum(np.abs(fd), np.finfo(float).tiny)
    return {"grad": g, "fd": fd, "relative_error": err}
