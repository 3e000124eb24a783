"""Fitting parameters to measured curves: optax gradient descent or Levenberg-Marquardt, with uncertainties.

:func:`calibrate` minimises the curve loss L(u) = sum r_k(u)^2
(:mod:`jaxdem.calibrate.loss`) over the unconstrained parameters u:

* ``method="optax"``: any optax ``GradientTransformation`` (default Adam) on
  ``jax.value_and_grad(L)``; one iteration = one gradient.
* ``method="gauss-newton"``: Levenberg-Marquardt on the residuals,
  J = dr/du by forward mode (``jax.jacfwd``: p tangents, cheap for the few
  parameters of a contact law), step (J^T J + lambda diag J^T J) du = -J^T r,
  lambda divided by 3 on success and multiplied by 4 on failure
  (Marquardt 1963; Nocedal & Wright 2006 §10.3); after an accepted step the
  next trial is evaluated with its Jacobian in one pass, so an accepted step
  costs one Jacobian (``jacobian_at_trial``); or, with
  ``jacobian_update="broyden"``, the secant version (Madsen, Nielsen &
  Tingleff 2004, §3.4): forward-run trials and rank-one Broyden updates of J,
  exact Jacobians only at the start and after a failed secant step; each step is also held
  inside a box |du_i| <= ``max_step`` (a trust region in the unconstrained
  parameters: without it a first Gauss-Newton step on a weakly identified
  parameter can land deep in a bound's flat sigmoid tail and stay there --
  seen on the Kharaz fit, where e went to its lower bound).

**Uncertainty** (both methods, at the optimum): the Gauss-Newton covariance
of nonlinear least squares,

    cov(u) = s^2 (J^T J)^-1,   s^2 = L / (m - p)   (m residuals, p parameters),

i.e. the residual variance estimated from the fit (what ``scipy.optimize.curve_fit``
returns with ``absolute_sigma=False``), carried to the physical parameters
by the transform's Jacobian D = d theta/du: cov(theta) = D cov(u) D. It is
exact for a linear model with Gaussian noise (tested) and a local estimate
otherwise.

Every model evaluation of the fit is counted in :attr:`CalibrationResult.evaluations`
(``forward``, ``gradient``, ``jacobian``), so costs can be compared with
black-box methods honestly (a gradient costs several forward runs: measure it).
Outside the count: one forward run at the initial parameters before the fit,
which checks the model's output (every curve returned, x non-decreasing as
``jnp.interp`` needs, no NaN or inf), and one at the optimum for
:attr:`CalibrationResult.prediction` (the same compiled program).
A model that returns non-finite values at the start, or a non-finite gradient
or Jacobian at an accepted iterate, stops the fit with an error naming the
parameters (a non-finite Levenberg-Marquardt *trial* is a rejected step).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._validate import count as _count, real as _real
from .loss import Curve, ParameterSpace, objective, predict_at


def _theta(space: ParameterSpace, u) -> dict:
    return {k: float(v) for k, v in space.to_physical(jnp.asarray(u)).items()}


def _check_inputs(space, curves) -> tuple:
    """The curves as a tuple, refusing an empty list or something that is not a Curve (and a space that is not one)."""
    if not isinstance(space, ParameterSpace):
        raise TypeError(f"space must be a ParameterSpace; got {type(space).__name__}")
    curves = tuple(curves)
    if not curves:
        raise ValueError("curves must hold at least one Curve; got none")
    for k, c in enumerate(curves):
        if not isinstance(c, Curve):
            raise TypeError(f"curves[{k}] must be a Curve; got {type(c).__name__}")
    return curves


def _check_prediction(curves, prediction, theta: dict) -> None:
    """Refuse a model output the curve loss would use silently wrongly (module doc): a missing curve, a pair
    of mismatched or non-1D arrays, NaN or inf, or a decreasing x (``jnp.interp`` assumes it increases)."""
    if not isinstance(prediction, Mapping):
        raise TypeError(f"the model must return {{curve name: (x, y)}}; got {type(prediction).__name__}")
    for c in curves:
        if c.name not in prediction:
            raise KeyError(f"the model returned no curve {c.name!r}; it returned {sorted(prediction)}")
        try:
            xm, ym = prediction[c.name]
        except (TypeError, ValueError):
            raise ValueError(f"the model's curve {c.name!r} must be a pair (x, y); got {type(prediction[c.name]).__name__}") from None
        xm, ym = np.asarray(xm, dtype=float), np.asarray(ym, dtype=float)
        if xm.ndim != 1 or xm.shape != ym.shape or xm.size == 0:
            raise ValueError(f"the model's curve {c.name!r}: x and y must be 1D of equal, non-zero length; got {xm.shape} and {ym.shape}")
        for axis, a in (("x", xm), ("y", ym)):
            if not np.all(np.isfinite(a)):
                k = int(np.argmin(np.isfinite(a)))
                raise ValueError(f"the model returned non-finite values: curve {c.name!r}, {axis}[{k}] = {float(a[k])!r}, at the parameters "
                                 f"{theta}")
        down = np.nonzero(np.diff(xm) < 0)[0]
        if down.size:
            k = int(down[0])
            raise ValueError(f"the model's curve {c.name!r}: x must be non-decreasing (the loss interpolates with jnp.interp); "
                             f"x[{k}] = {float(xm[k])!r} > x[{k + 1}] = {float(xm[k + 1])!r} at the parameters {theta}: reverse x and y "
                             f"(or sort them) in the model")


def _finite_or_raise(what: str, value, space, u, when: str = "") -> None:
    """Stop with the parameters named where the fit would otherwise go on with NaN (and end in a failed SVD)."""
    if not bool(np.all(np.isfinite(np.asarray(value)))):
        hint = ("; a derivative through a long chaotic rollout overflows: try windowed backpropagation"
                if what in ("gradient", "Jacobian") else "")
        raise ValueError(f"the model returned non-finite values: its {what} is NaN or inf at the parameters "
                         f"{_theta(space, u)}{when}{hint}")




@dataclasses.dataclass
class CalibrationResult:
    """What :func:`calibrate` (or :func:`jaxdem.calibrate.blackbox.cma_es`) found.

    Attributes:
      params: fitted physical parameters {name: value}.
      loss: final loss L.
      loss_history: (iterations + 1,) L at every accepted iterate, the start included.
      params_history: {name: (iterations + 1,)} the iterates.
      cost_history: (iterations + 1, 3) cumulative (forward, gradient, jacobian) evaluations when each iterate was reached.
      covariance: (p, p) Gauss-Newton covariance of the physical parameters (order of ``names``).
      std: {name: standard deviation} (square roots of the covariance's diagonal).
      evaluations: counts of model evaluations by kind (``forward``, ``gradient``, ``jacobian``).
      wall_time: seconds spent (compilation included).
      curves: the measured curves; prediction: the model's curves at the optimum {name: (x, y)}.
    """

    params: dict
    loss: float
    loss_history: np.ndarray
    params_history: dict
    covariance: np.ndarray
    std: dict
    evaluations: dict
    wall_time: float
    curves: tuple
    prediction: dict
    names: list
    cost_history: np.ndarray | None = None

    def simulations_to_reach(self, target: float, gradient_cost: float = 1.0, jacobian_cost: float = 1.0) -> float:
        """Forward-run equivalents spent until the loss first fell to ``target`` (inf if never), costing a
        gradient and a Jacobian at their measured multiples of a forward run."""
        hit = np.nonzero(self.loss_history <= target)[0]
        if hit.size == 0:
            return float("inf")
        f, g, j = self.cost_history[hit[0]]
        return float(f + gradient_cost * g + jacobian_cost * j)

    def correlation(self) -> np.ndarray:
        d = np.sqrt(np.diag(self.covariance))
        return self.covariance / np.outer(d, d)

    def plot(self, axes=None, path=None):
        """Model (line) against data (markers), one panel per curve; returns the figure."""
        import matplotlib

        if axes is None and path is not None:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        n = len(self.curves)
        if axes is None:
            fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.4), squeeze=False)
            axes = axes[0]
        else:
            axes = np.atleast_1d(axes)
            fig = axes[0].figure
        for ax, c in zip(axes, self.curves):
            xm, ym = (np.asarray(a) for a in self.prediction[c.name])
            ax.plot(c.x, c.y, "o", ms=4, label="data")
            ax.plot(xm, ym, "-", label="model")
            ax.plot(c.x, np.interp(c.x, xm, ym), "x", ms=4, label="model at data x")
            ax.set_title(c.name, fontsize=9)
            ax.legend(fontsize=7)
        text = ", ".join(f"{k} = {v:.4g} ± {self.std[k]:.2g}" for k, v in self.params.items())
        fig.suptitle(f"{text}; loss {self.loss:.3g}", fontsize=9)
        fig.tight_layout()
        if path is not None:
            fig.savefig(path, dpi=120)
        return fig


def gauss_newton_covariance(jacobian, residuals, transform_jacobian=None) -> np.ndarray:
    """cov = s^2 (J^T J)^-1 with s^2 = |r|^2 / (m - p), carried by D = d theta/du if given (module doc)."""
    j, r = np.asarray(jacobian, dtype=float), np.asarray(residuals, dtype=float)
    m, p = j.shape
    if m <= p:
        raise ValueError(f"the covariance needs more residuals ({m}) than parameters ({p})")
    s2 = float(r @ r) / (m - p)
    cov = s2 * np.linalg.pinv(j.T @ j)
    if transform_jacobian is not None:
        d = np.asarray(transform_jacobian, dtype=float)
        cov = cov * np.outer(d, d)
    return cov


def _finish(space, residual_fn, u, history, counts, t0, curves, model, jacobian=None, costs=None, residual=None,
            jacobian_fn=None) -> CalibrationResult:
    """The result at ``u``; ``jacobian`` and ``residual`` at ``u`` are reused when the fit has them, and so is
    the fit's compiled ``jacobian_fn`` (a fresh ``jacfwd`` wrapper would compile the Jacobian program again)."""
    final_costs = np.array(costs, dtype=float) if costs is not None else None
    if jacobian is None or residual is None:  # one compiled pass gives both
        jacobian_fn = jacobian_fn or jax.jit(jacobian_and_residual(residual_fn))
        jacobian, residual = jacobian_fn(jnp.asarray(u))
        counts["jacobian"] += 1
    _finite_or_raise("residual", residual, space, u, " (the optimum)")
    _finite_or_raise("Jacobian", jacobian, space, u, " (the optimum: the covariance needs it)")
    r = residual
    cov = gauss_newton_covariance(jacobian, r, space.transform_jacobian(u))
    theta = {k: float(v) for k, v in space.to_physical(jnp.asarray(u)).items()}
    prediction = {k: tuple(np.asarray(a) for a in v) for k, v in jax.jit(model)(space.to_physical(jnp.asarray(u))).items()}
    hist = np.array(history)
    params_history = {name: np.array([float(space.parameters[i].to_physical(h[i])) for h in hist[:, 1:]]) for i, name in enumerate(space.names)}
    return CalibrationResult(
        theta, float(r @ r), hist[:, 0], params_history, cov, {k: float(np.sqrt(cov[i, i])) for i, k in enumerate(space.names)},
        dict(counts), time.perf_counter() - t0, tuple(curves), prediction, space.names, final_costs,
    )


def jacobian_and_residual(residual_fn: Callable) -> Callable:
    """``u -> (J, r)``: the residuals and their forward-mode Jacobian dr/du from one ``jacfwd`` pass
    (the primal is computed once, beside the p tangents)."""

    def residual_and_aux(u):
        r = residual_fn(u)
        return r, r

    return jax.jacfwd(residual_and_aux, has_aux=True)


def calibrate(
    model: Callable[[dict], Mapping],
    space: ParameterSpace,
    curves: Sequence[Curve],
    method: str = "optax",
    optimizer: optax.GradientTransformation | None = None,
    iterations: int = 50,
    tolerance: float = 0.0,
    damping: float = 1e-3,
    max_step: float = 1.0,
    progress: bool = False,
    callback: Callable[[int, dict, float], None] | None = None,
    jacobian_at_trial: bool = True,
    jacobian_update: str = "exact",
) -> CalibrationResult:
    """Fit ``space``'s parameters so that ``model(theta)`` matches ``curves``.

    Args:
      model: pure ``{name: value} -> {curve name: (x_model, y_model)}`` (x_model non-decreasing: checked on
        its output at the initial parameters); it is ``jit``-ed with its gradient or Jacobian.
      space: the parameters (initial values, bounds, log scale).
      curves: measured :class:`~jaxdem.calibrate.loss.Curve` s (at least one).
      method: ``"optax"`` or ``"gauss-newton"`` (Levenberg-Marquardt), see the module doc.
      optimizer: the optax transformation (default ``optax.adam(0.05)``); optax only.
      iterations: the most iterations (gradients or Jacobians), a positive integer.
      tolerance: stop once the loss is below it (finite, >= 0).
      damping: initial Levenberg-Marquardt lambda (finite, > 0).
      max_step: largest change of any unconstrained parameter in one Levenberg-Marquardt step (> 0; inf: no
        trust box).
      progress: a tqdm bar with the current loss.
      callback: ``callback(iteration, theta, loss)`` after each iteration.
      jacobian_at_trial: Levenberg-Marquardt only: after an accepted step, evaluate the next trial point
        with its Jacobian in one forward-mode pass (``jacfwd(..., has_aux=True)`` returns J and r
        together), so an accepted step needs no second pass for its Jacobian; after a rejection the next
        trial is a forward run (rejections come in runs near the optimum). ``False``: every trial is a
        forward run and the Jacobian is computed once a step is accepted.
      jacobian_update: Levenberg-Marquardt only. ``"exact"``: a forward-mode Jacobian at every accepted
        point. ``"broyden"``: the secant version of Levenberg-Marquardt (Madsen, Nielsen & Tingleff 2004,
        §3.4): trials are forward runs, and an accepted step updates J by Broyden's rank-one formula
        J <- J + (r_new - r - J s) s^T / (s^T s), which costs nothing. The exact Jacobian is computed at
        the start and when a step fails with an updated J (so that a failure is never blamed on a stale
        J; lambda is kept then). ``jacobian_at_trial`` is ignored.
    """
    if method not in ("optax", "gauss-newton"):
        raise ValueError(f"method must be 'optax' or 'gauss-newton'; got {method!r}")
    iterations = _count("iterations", iterations)
    tol = _real("tolerance", tolerance)
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tolerance must be finite and >= 0; got {tolerance!r}")
    if method == "gauss-newton":  # Levenberg-Marquardt's own options
        lam0 = _real("damping", damping)
        if not (np.isfinite(lam0) and lam0 > 0):  # lambda = 0 never grows: a rejected step would be retried for ever
            raise ValueError(f"damping must be finite and > 0 (the initial Levenberg-Marquardt lambda); got {damping!r}")
        step_cap = _real("max_step", max_step)
        if not step_cap > 0:  # 0 or NaN: every trial is the start, and the fit returns it unchanged
            raise ValueError(f"max_step must be > 0 (inf: no trust box); got {max_step!r}")
    if jacobian_update not in ("exact", "broyden"):
        raise ValueError(f"jacobian_update must be 'exact' or 'broyden'; got {jacobian_update!r}")
    curves = _check_inputs(space, curves)
    residual_fn, loss_fn = objective(model, space, curves)
    counts = {"forward": 0, "gradient": 0, "jacobian": 0}
    t0 = time.perf_counter()
    u = jnp.asarray(space.initial())
    _check_prediction(curves, jax.jit(model)(space.to_physical(u)), _theta(space, u))  # uncounted (module doc)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=iterations, desc=f"calibrate ({method})", dynamic_ncols=True)

    def report(k, loss):
        if bar is not None:
            bar.set_postfix_str(f"loss {loss:.3e}", refresh=False)
            bar.update(1)
        if callback is not None:
            callback(k, {n: float(v) for n, v in space.to_physical(u).items()}, loss)

    if method == "optax":
        opt = optimizer or optax.adam(0.05)
        state = opt.init(u)
        value_and_grad = jax.jit(jax.value_and_grad(loss_fn))
        history, costs = [], []
        for k in range(iterations):
            loss, g = value_and_grad(u)
            counts["gradient"] += 1
            _finite_or_raise("loss", loss, space, u, f" (iteration {k})")
            _finite_or_raise("gradient", g, space, u, f" (iteration {k})")
            history.append([float(loss), *np.asarray(u)])
            costs.append([counts["forward"], counts["gradient"], counts["jacobian"]])
            if float(loss) <= tolerance:
                break
            updates, state = opt.update(g, state, u)
            u = optax.apply_updates(u, updates)
            report(k, float(loss))
        else:
            history.append([float(loss_fn(u)), *np.asarray(u)])
            counts["forward"] += 1
            costs.append([counts["forward"], counts["gradient"], counts["jacobian"]])
        jac = r = jac_and_res = None
        exact = True
    else:
        jac_and_res = jax.jit(jacobian_and_residual(residual_fn))
        res_fn = jax.jit(residual_fn)
        jac, r = jac_and_res(u)
        counts["jacobian"] += 1
        _finite_or_raise("residual", r, space, u, " (the start)")
        _finite_or_raise("Jacobian", jac, space, u, " (the start)")
        history = [[float(r @ r), *np.asarray(u)]]
        costs = [[counts["forward"], 0, counts["jacobian"]]]
        lam = damping
        accepted = True  # rejections cluster (near the optimum, at the loss's rounding floor): after one, trials are forward runs
        broyden = jacobian_update == "broyden"
        exact = True  # whether jac is the exact Jacobian at u (not a secant update)
        for k in range(iterations):
            if history[-1][0] <= tolerance:
                break
            a = jac.T @ jac
            g = jac.T @ r
            step = -jnp.linalg.solve(a + lam * jnp.diag(jnp.maximum(jnp.diag(a), 1e-12 * jnp.max(jnp.diag(a)))), g)
            trial = u + jnp.clip(step, -max_step, max_step)
            with_jacobian = jacobian_at_trial and accepted and not broyden
            if with_jacobian:
                jac_new, r_new = jac_and_res(trial)
                counts["jacobian"] += 1
            else:
                r_new = res_fn(trial)
                counts["forward"] += 1
            accepted = bool(jnp.isfinite(r_new @ r_new)) and float(r_new @ r_new) < history[-1][0]
            if accepted:
                s_u = trial - u
                u, r_old, r, lam = trial, r, r_new, lam / 3.0
                history.append([float(r @ r), *np.asarray(u)])
                costs.append([counts["forward"], counts["gradient"], counts["jacobian"]])
                if with_jacobian:
                    jac = jac_new
                elif broyden:
                    jac = jac + jnp.outer(r - r_old - jac @ s_u, s_u) / (s_u @ s_u)
                    exact = False
                else:
                    jac = jac_and_res(u)[0]
                    counts["jacobian"] += 1
                _finite_or_raise("Jacobian", jac, space, u, f" (iteration {k})")
            elif broyden and not exact:  # the step may have failed on a stale secant J: refresh it, keep lambda
                jac = jac_and_res(u)[0]
                counts["jacobian"] += 1
                _finite_or_raise("Jacobian", jac, space, u, f" (iteration {k})")
                exact = True
            else:
                lam *= 4.0
                if lam > 1e10:
                    break
            report(k, history[-1][0])
    if bar is not None:
        bar.close()
    if not exact:  # the covariance needs the exact Jacobian at the optimum, not the last secant update
        jac = None
    return _finish(space, residual_fn, np.asarray(u), history, counts, t0, curves, model, jac, costs, r, jac_and_res)


__all__ = ["CalibrationResult", "calibrate", "gauss_newton_covariance", "jacobian_and_residual", "predict_at"]
