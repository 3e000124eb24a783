"""Black-box calibration for comparison: CMA-ES (Hansen 2016) through the ``cma`` package.

CMA-ES samples a population of parameter vectors u from a Gaussian, ranks
them by the loss and adapts the Gaussian's mean and covariance; it needs no
gradient. Every loss evaluation is one simulation; the population is
evaluated as one batched (``vmap``-ed) call, which is the fair setting for a
method that is embarrassingly parallel. The same unconstrained parameters u
and the same loss as :func:`jaxdem.calibrate.fit.calibrate` are used, and
the result is a :class:`~jaxdem.calibrate.fit.CalibrationResult` whose
``evaluations["forward"]`` counts the simulations.

References:
  N. Hansen (2016) The CMA evolution strategy: a tutorial, arXiv:1604.00772.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import count as _count, real as _real
from .fit import CalibrationResult, _check_inputs, _check_prediction, _finish, _theta
from .loss import Curve, ParameterSpace, curve_loss, objective


def cma_es(
    model: Callable[[dict], Mapping],
    space: ParameterSpace,
    curves: Sequence[Curve],
    sigma0: float = 0.5,
    max_evaluations: int = 1000,
    tolerance: float = 0.0,
    population: int | None = None,
    seed: int = 1,
) -> CalibrationResult:
    """Minimise the curve loss with CMA-ES in the unconstrained u, from ``space``'s initial values.

    Stops at ``max_evaluations`` simulations or once the best loss is below ``tolerance``.
    ``loss_history`` holds the best loss so far after each generation (the start included).
    """
    import cma

    s0 = _real("sigma0", sigma0)
    if not (np.isfinite(s0) and s0 > 0):
        raise ValueError(f"sigma0 must be finite and > 0; got {sigma0!r}")
    max_evaluations = _count("max_evaluations", max_evaluations)
    t = _real("tolerance", tolerance)
    if not (np.isfinite(t) and t >= 0):
        raise ValueError(f"tolerance must be finite and >= 0; got {tolerance!r}")
    curves = _check_inputs(space, curves)
    residual_fn, loss_fn = objective(model, space, curves)
    batch_loss = jax.jit(jax.vmap(loss_fn))
    counts = {"forward": 0, "gradient": 0, "jacobian": 0}
    t0 = time.perf_counter()
    u0 = space.initial()
    options = {"seed": seed, "verbose": -9, "maxfevals": max_evaluations}
    if population:
        options["popsize"] = int(population)
    es = cma.CMAEvolutionStrategy(u0, sigma0, options)
    # the start's forward run also checks the model's output (as calibrate does)
    first = jax.jit(model)(space.to_physical(jnp.asarray(u0)))
    _check_prediction(curves, first, _theta(space, u0))
    best_u, best = u0, float(curve_loss(curves, first))
    counts["forward"] += 1
    history, costs = [[best, *u0]], [[1, 0, 0]]
    while not es.stop() and counts["forward"] < max_evaluations and best > tolerance:
        xs = es.ask()
        losses = np.asarray(batch_loss(jnp.asarray(np.array(xs))))
        counts["forward"] += len(xs)
        losses = np.where(np.isfinite(losses), losses, np.inf)
        es.tell(xs, losses.tolist())
        k = int(np.argmin(losses))
        if losses[k] < best:
            best, best_u = float(losses[k]), np.asarray(xs[k])
        history.append([best, *best_u])
        costs.append([counts["forward"], 0, 0])
    return _finish(space, residual_fn, best_u, history, counts, t0, curves, model, costs=costs)
