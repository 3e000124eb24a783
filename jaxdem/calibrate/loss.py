"""Parameters with bounds and log scale, measured curves, and the loss between model and data.

**Parameter transforms.** An optimiser works on unconstrained numbers u;
a :class:`Parameter` maps u to its physical value theta:

    plain                    theta = u
    log                      theta = exp(u)                                  (theta > 0; steps are relative)
    bounded [a, b]           theta = a + (b - a) sigmoid(u)
    log and bounded [a, b]   theta = exp(ln a + (ln b - ln a) sigmoid(u))

so that any u gives an admissible theta (E > 0, 0 <= mu, 0 < e <= 1 ...).

**Curve loss.** A measured :class:`Curve` has its own x-axis; the model's
curve (x_m, y_m), x_m increasing, is linearly interpolated onto it
(``jnp.interp``, differentiable in x_m and y_m; outside the model's range
the end value is held), and the loss over several curves c with n_c points,
weights w_c and scales s_c is

    L = sum_c (w_c / n_c) sum_i ((y_m(x_ci) - y_ci) / s_c)^2 = sum_k r_k^2 ,

the residual vector r (for Gauss-Newton) being the terms' square roots with
sign. The default scale is the RMS of the measured y, so that every curve
counts as a relative error whatever its units.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import real as _real




@dataclasses.dataclass(frozen=True)
class Parameter:
    """One calibrated parameter.

    Attributes:
      name: the key under which the model receives it.
      initial: starting value theta_0 (a finite real number, inside the bounds).
      lower, upper: optional bounds (both or neither; finite: a half-infinite range is ``log=True``
        without bounds, or a finite upper bound far away).
      log: optimise ln theta (theta > 0): steps are relative, which suits E and other scales.
    """

    name: str
    initial: float
    lower: float | None = None
    upper: float | None = None
    log: bool = False

    def __post_init__(self):
        object.__setattr__(self, "initial", _real(f"Parameter {self.name!r}: initial", self.initial))
        for bound in ("lower", "upper"):
            value = getattr(self, bound)
            if value is not None:
                v = _real(f"Parameter {self.name!r}: {bound}", value)
                if not np.isfinite(v):  # the sigmoid map a + (b - a) s(u) is inf - inf = NaN for an infinite bound
                    raise ValueError(f"Parameter {self.name!r}: {bound} must be finite (or both bounds None); got {value!r}")
                object.__setattr__(self, bound, v)
        if (self.lower is None) != (self.upper is None):
            raise ValueError(f"Parameter {self.name!r}: give both lower and upper bounds or neither")
        if self.lower is not None and not self.lower < self.upper:
            raise ValueError(f"Parameter {self.name!r}: lower ({self.lower}) must be < upper ({self.upper})")
        if self.log and (self.initial <= 0 or (self.lower is not None and self.lower <= 0)):
            raise ValueError(f"Parameter {self.name!r}: log=True needs initial and lower > 0; got initial={self.initial}, lower={self.lower}")
        if self.lower is not None and not self.lower < self.initial < self.upper:
            raise ValueError(f"Parameter {self.name!r}: initial ({self.initial}) must be strictly inside ({self.lower}, {self.upper})")
        if not np.isfinite(self.initial):
            raise ValueError(f"Parameter {self.name!r}: initial must be finite; got {self.initial}")

    def _range(self):
        if self.log:
            return np.log(self.lower), np.log(self.upper)
        return self.lower, self.upper

    def to_physical(self, u):
        """theta(u) (see module doc)."""
        if self.lower is None:
            return jnp.exp(u) if self.log else u
        a, b = self._range()
        u = a + (b - a) * jax.nn.sigmoid(u)
        return jnp.clip(jnp.exp(u), self.lower, self.upper) if self.log else u  # clip: exp(ln b) may round above b

    def to_unconstrained(self, theta):
        """u(theta), the inverse of :meth:`to_physical`."""
        v = np.log(theta) if self.log else np.asarray(theta, dtype=float)
        if self.lower is not None:
            a, b = self._range()
            f = (v - a) / (b - a)
            v = np.log(f) - np.log1p(-f)
        return v


@dataclasses.dataclass(frozen=True)
class ParameterSpace:
    """An ordered set of :class:`Parameter` s: the vector u <-> a dict of physical values."""

    parameters: tuple[Parameter, ...]

    def __init__(self, parameters: Sequence[Parameter]):
        names = [p.name for p in parameters]
        if len(set(names)) != len(names):
            raise ValueError(f"ParameterSpace: parameter names must be unique; got {names}")
        if not names:
            raise ValueError("ParameterSpace needs at least one Parameter")
        object.__setattr__(self, "parameters", tuple(parameters))

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.parameters]

    def initial(self) -> np.ndarray:
        """u_0, the unconstrained starting vector."""
        return np.array([p.to_unconstrained(p.initial) for p in self.parameters], dtype=float)

    def to_physical(self, u) -> dict:
        return {p.name: p.to_physical(u[i]) for i, p in enumerate(self.parameters)}

    def to_unconstrained(self, theta: Mapping) -> np.ndarray:
        return np.array([p.to_unconstrained(theta[p.name]) for p in self.parameters], dtype=float)

    def transform_jacobian(self, u) -> np.ndarray:
        """d theta / d u (diagonal, as a vector): carries covariances from u to theta."""
        return np.array([float(jax.grad(p.to_physical)(jnp.asarray(u[i], dtype=float))) for i, p in enumerate(self.parameters)])


@dataclasses.dataclass(frozen=True)
class Curve:
    """A measured curve y(x) (host arrays); the model must return a curve of the same ``name``.

    Attributes:
      name: key of the model's output curve.
      x, y: (n,) measured points (any order of x).
      weight: w_c in the loss (finite, > 0).
      scale: s_c (finite, > 0); default the RMS of y.
    """

    name: str
    x: np.ndarray
    y: np.ndarray
    weight: float = 1.0
    scale: float | None = None

    def __post_init__(self):
        x, y = np.asarray(self.x, dtype=float), np.asarray(self.y, dtype=float)
        if x.ndim != 1 or x.shape != y.shape or x.size == 0:
            raise ValueError(f"Curve {self.name!r}: x and y must be 1D of equal, non-zero length; got {x.shape} and {y.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError(f"Curve {self.name!r}: x and y must be finite")
        w = _real(f"Curve {self.name!r}: weight", self.weight)
        if not (np.isfinite(w) and w > 0):
            raise ValueError(f"Curve {self.name!r}: weight must be finite and > 0; got {self.weight!r}")
        object.__setattr__(self, "weight", w)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        if self.scale is None:
            s = float(np.sqrt(np.mean(y**2)))
            if not (np.isfinite(s) and s > 0):
                raise ValueError(f"Curve {self.name!r}: scale must be > 0 (the RMS of y is {s!r}: give scale=)")
        else:
            s = _real(f"Curve {self.name!r}: scale", self.scale)
            if not (np.isfinite(s) and s > 0):  # scale=inf would make every residual 0: a fit to nothing
                raise ValueError(f"Curve {self.name!r}: scale must be finite and > 0; got {self.scale!r}")
        object.__setattr__(self, "scale", s)


def predict_at(curve: Curve, model_x, model_y):
    """The model curve (x_m increasing) linearly interpolated at the measured x."""
    return jnp.interp(jnp.asarray(curve.x), model_x, model_y)


def residuals(curves: Sequence[Curve], prediction: Mapping) -> jnp.ndarray:
    """The residual vector r (sum r^2 = loss, module doc) from the model's ``{name: (x_m, y_m)}``."""
    if not curves:
        raise ValueError("curves must hold at least one Curve; got none")
    parts = []
    for c in curves:
        if c.name not in prediction:
            raise KeyError(f"the model returned no curve {c.name!r}; it returned {sorted(prediction)}")
        xm, ym = prediction[c.name]
        parts.append(jnp.sqrt(c.weight / c.x.size) * (predict_at(c, xm, ym) - c.y) / c.scale)
    return jnp.concatenate(parts)


def curve_loss(curves: Sequence[Curve], prediction: Mapping) -> jnp.ndarray:
    """L = sum r^2 over all curves (module doc)."""
    r = residuals(curves, prediction)
    return jnp.sum(r * r)


def objective(model: Callable[[dict], Mapping], space: ParameterSpace, curves: Sequence[Curve]):
    """``(residual_fn, loss_fn)`` of the unconstrained vector u, for ``grad``/``jacfwd``/``jit``."""
    curves = tuple(curves)

    def residual_fn(u):
        return residuals(curves, model(space.to_physical(u)))

    def loss_fn(u):
        r = residual_fn(u)
        return jnp.sum(r * r)

    return residual_fn, loss_fn
