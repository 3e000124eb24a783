"""Particle size distributions (O'Sullivan section 7.3): monodisperse, uniform,
lognormal, and a grading (sieve) curve given as a table; by number or by mass.

Every distribution is a small frozen dataclass with

* ``cdf(r)``: the *number* cumulative distribution of radii (what a
  Kolmogorov–Smirnov test of sampled radii compares with), and
* ``sample(key, n)``: ``n`` radii drawn from it with a ``jax.random`` key
  (inverse-transform sampling, reproducible from the key).

"By mass" means the distribution describes the fraction of the *solid mass*
(volume) in each size class, as a sieve analysis does. The number density then
follows from dividing by the particle volume, r^3 in 3D spheres, r^2 for 2D
disks of constant thickness (``dim=2``): f_N(r) ∝ f_M(r) / r^dim.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

_GRID = 4096  # points of the tabulated number CDF for by-mass distributions


def _check_by(by: str) -> None:
    if by not in ("number", "mass"):
        raise ValueError(f"by must be 'number' or 'mass'; got {by!r}")


def _check_dim(dim: int) -> None:
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3; got {dim!r}")


def _uniforms(key, n: int) -> np.ndarray:
    if int(n) < 1:
        raise ValueError(f"n must be >= 1; got {n}")
    return np.asarray(jax.random.uniform(key, (int(n),), dtype=jax.numpy.float32 if not jax.config.jax_enable_x64 else jax.numpy.float64))


class _Tabulated:
    """Shared machinery: a number CDF tabulated on a grid in [r_min, r_max], inverted by interpolation."""

    def _grid(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def cdf(self, r):
        grid, cdf = self._grid()
        return np.interp(np.asarray(r, float), grid, cdf, left=0.0, right=1.0)

    def sample(self, key, n: int) -> np.ndarray:
        """``n`` radii [m] drawn with ``key`` (a ``jax.random`` key)."""
        grid, cdf = self._grid()
        return np.interp(_uniforms(key, n), cdf, grid)


def _number_cdf_from_mass_pdf(grid: np.ndarray, mass_pdf: np.ndarray, dim: int) -> np.ndarray:
    """Number CDF on ``grid`` from a mass (volume) density: f_N ∝ f_M / r^dim (trapezoid rule)."""
    f = mass_pdf / grid**dim
    c = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(grid))])
    return c / c[-1]


@dataclasses.dataclass(frozen=True)
class Monodisperse:
    """All particles of radius ``radius`` [m]."""

    radius: float

    def __post_init__(self):
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"radius must be finite and > 0 m; got {self.radius}")

    def cdf(self, r):
        return (np.asarray(r, float) >= self.radius).astype(float)

    def sample(self, key, n: int) -> np.ndarray:
        return np.full(len(_uniforms(key, n)), float(self.radius))


@dataclasses.dataclass(frozen=True)
class Uniform(_Tabulated):
    """Radii uniform in [r_min, r_max], by number, or by mass (equal mass in equal radius intervals)."""

    r_min: float
    r_max: float
    by: str = "number"
    dim: int = 3

    def __post_init__(self):
        _check_by(self.by), _check_dim(self.dim)
        if not (0 < self.r_min < self.r_max < np.inf):
            raise ValueError(f"need 0 < r_min < r_max; got r_min = {self.r_min}, r_max = {self.r_max}")

    def _grid(self):
        grid = np.linspace(self.r_min, self.r_max, _GRID)
        if self.by == "number":
            return grid, (grid - self.r_min) / (self.r_max - self.r_min)
        return grid, _number_cdf_from_mass_pdf(grid, np.ones_like(grid), self.dim)


@dataclasses.dataclass(frozen=True)
class LogNormal(_Tabulated):
    """ln r normal with median ``median`` [m] and standard deviation ``sigma`` (of ln r),
    by number or by mass, truncated to [median e^{-4 sigma}, median e^{4 sigma}] unless
    ``r_min``/``r_max`` are given."""

    median: float
    sigma: float
    by: str = "number"
    dim: int = 3
    r_min: float | None = None
    r_max: float | None = None

    def __post_init__(self):
        _check_by(self.by), _check_dim(self.dim)
        if not (np.isfinite(self.median) and self.median > 0):
            raise ValueError(f"median must be finite and > 0 m; got {self.median}")
        if not (np.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"sigma must be finite and > 0; got {self.sigma}")

    def _bounds(self):
        lo = self.median * np.exp(-4 * self.sigma) if self.r_min is None else self.r_min
        hi = self.median * np.exp(4 * self.sigma) if self.r_max is None else self.r_max
        if not 0 < lo < hi:
            raise ValueError(f"need 0 < r_min < r_max; got {lo}, {hi}")
        return lo, hi

    def _grid(self):
        lo, hi = self._bounds()
        grid = np.geomspace(lo, hi, _GRID)
        from scipy import stats  # here, not at import: scipy.stats alone takes ~1 s to import

        law = stats.lognorm(s=self.sigma, scale=self.median)
        if self.by == "number":
            c = law.cdf(grid)
            return grid, (c - c[0]) / (c[-1] - c[0])
        return grid, _number_cdf_from_mass_pdf(grid, law.pdf(grid), self.dim)


@dataclasses.dataclass(frozen=True)
class Grading(_Tabulated):
    """A grading (sieve) curve: ``percent_passing[i]`` % of the solid mass (or number, with
    ``by='number'``) is finer than size ``sizes[i]``. Sizes are **diameters** [m], as
    sieves are; the curve is interpolated linearly in log size between the given points
    (the usual semi-log grading chart), and must rise from 0 % to 100 %.
    """

    sizes: tuple
    percent_passing: tuple
    by: str = "mass"
    dim: int = 3

    def __post_init__(self):
        _check_by(self.by), _check_dim(self.dim)
        d = np.asarray(self.sizes, float)
        p = np.asarray(self.percent_passing, float)
        if d.ndim != 1 or d.shape != p.shape or len(d) < 2:
            raise ValueError("sizes and percent_passing must be 1-D of the same length >= 2")
        if not (np.all(d > 0) and np.all(np.diff(d) > 0)):
            raise ValueError(f"sizes must be > 0 and strictly increasing; got {list(d)}")
        if not np.all(np.diff(p) >= 0) or p[0] != 0 or p[-1] != 100:
            raise ValueError(f"percent_passing must rise from 0 to 100 (non-decreasing); got {list(p)}")

    def _grid(self):
        d = np.asarray(self.sizes, float)
        p = np.asarray(self.percent_passing, float) / 100
        log_grid = np.linspace(np.log(d[0]), np.log(d[-1]), _GRID)
        passing = np.interp(log_grid, np.log(d), p)  # fraction finer than each grid diameter
        radius = 0.5 * np.exp(log_grid)
        if self.by == "number":
            return radius, passing
        # mass density per unit radius from the passing curve, then divide by the volume
        mass_pdf = np.gradient(passing, radius)
        return radius, _number_cdf_from_mass_pdf(radius, np.maximum(mass_pdf, 0.0), self.dim)

    def passing(self, radii, weights: str | None = None) -> np.ndarray:
        """Percent (by ``self.by``) of ``radii`` finer than each sieve size: the curve a
        sample reproduces (compare with ``percent_passing``)."""
        r = np.asarray(radii, float)
        w = r**self.dim if (weights or self.by) == "mass" else np.ones_like(r)
        d = np.asarray(self.sizes, float)
        return np.array([100 * w[2 * r <= s].sum() / w.sum() for s in d])
