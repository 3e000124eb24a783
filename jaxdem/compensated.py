"""Compensated positions: float32 coordinates that keep their accuracy far from the origin.

A float coordinate x is resolved to its spacing ulp(x), about eps |x| (float32:
eps = 1.2e-7). Two parts of a DEM step lose that much. The drift
x <- x + dt v drops every step below half a spacing (a 1 mm sphere 1 m from the
origin is resolved to 0.06 um: a 0.1 m/s impact at dt = 1e-7 s never happens,
shared/NOTES.md). And a contact's overlap is computed from two rounded
coordinates, so it is wrong by up to a spacing, eps |x| instead of eps R.

Compensated positions keep, beside each rounded coordinate x, the part r of the
position that the rounding left out (|r| <= ulp(x)/2), so that the position is
x + r to about eps^2 |x| (the double-length or "float-float" representation,
Dekker 1971, Numer. Math. 18:224-242):

- the drift is an error-free sum (TwoSum: Knuth, *The Art of Computer Programming*
  vol. 2, §4.2.2, theorem B; Moller 1965): with y = dt v + r,
  s = fl(x + y), b = s - x, r' = (x - (s - b)) + (y - b) give s + r' = x + y
  exactly, whatever the magnitudes (Kahan's compensated summation, 1965, is the
  same idea with one ordering assumed), so no step is lost;
- a branch vector is fl(x_j - x_i) + (r_j - r_i): a subtraction is correctly
  rounded, so the first term is wrong by eps |x_j - x_i| only (the cancellation
  amplifies the operands' rounding, which the second term restores), and a
  contact's overlap is resolved to about eps (R_i + R_j), as at the origin;
- a sphere-wall distance likewise, ((x - p) + (r - r_p)) . n with r_p the
  residual of the wall's point (a moving wall drifts by the same TwoSum).

Everything else reads the rounded coordinates, at most one spacing off: the
neighbour grid and the list's rebuild test, the wall table, records and
pictures, the gravitational energy. :func:`jaxdem.simulate.check_resolution`
keeps that spacing below :data:`COMPENSATED_RESOLUTION_RATIO` R_min (1e-3: a
float32 scene up to ~8,000 R_min from the origin, against ~80 R_min for plain
coordinates, :data:`MAX_RESOLUTION_RATIO`), a small fraction of any practical skin.

They are switched on by themselves where a scene needs them: by
:meth:`jaxdem.State.create` when float64 positions are rounded to float32
coordinates beyond the plain limit (the residuals then hold what the rounding
cut off, so the scene starts where it was placed), and by :func:`jaxdem.init`
for any float32 state beyond it (zero residuals; ``init(check=False)`` neither
switches them on nor refuses the scene: :func:`jaxdem.simulate.compensate_if_needed`
does the first by hand, as :func:`jaxdem.job.resume` does for its template). :func:`enable` does it
explicitly, e.g. for a scene that will move far from the origin during the
run. float64 scenes never need them. Not combined with periodic cells (their
coordinates stay inside the cell) or rigid clumps (their members are placed
from the body's position each step; :func:`jaxdem.clump.attach` drops them).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

#: the largest float spacing of the coordinates, relative to the smallest radius, that ``init`` accepts for plain
#: coordinates (beyond it a float32 overlap or step is lost to rounding, shared/NOTES.md)
MAX_RESOLUTION_RATIO = 1e-5
#: the same for compensated ones: what is left at the coordinates' spacing is the neighbour grid and the list's
#: rebuild test, which must stay far below the skin
COMPENSATED_RESOLUTION_RATIO = 1e-3


def resolution(state) -> tuple[float, float, float]:
    """(largest |coordinate| of the particles and wall points, the float spacing there, R_min) of ``state``."""
    extent = float(jnp.max(jnp.abs(state.position)))
    if state.walls is not None and state.walls.count:
        extent = max(extent, float(jnp.max(jnp.abs(state.walls.point))))
    return extent, float(np.spacing(np.asarray(extent, state.position.dtype))), float(jnp.min(state.radius))


def needed(state) -> bool:
    """Whether the coordinates of ``state`` are too coarse for plain use (spacing > MAX_RESOLUTION_RATIO R_min)."""
    _, spacing, r_min = resolution(state)
    return spacing > MAX_RESOLUTION_RATIO * r_min


def two_sum(a: Array, b: Array) -> tuple[Array, Array]:
    """Knuth's error-free sum: ``s = fl(a + b)`` and ``e`` with ``s + e = a + b`` exactly (any magnitudes)."""
    s = a + b
    b_virtual = s - a
    return s, (a - (s - b_virtual)) + (b - b_virtual)


def drift(x: Array, residual: Array, step: Array) -> tuple[Array, Array]:
    """``x + residual + step`` as a rounded coordinate and its new residual."""
    return two_sum(x, step + residual)


def difference(x: Array, residual: Array | None, i, j) -> Array:
    """Branch vectors ``x_j - x_i`` of the compensated positions (plain differences when ``residual`` is None)."""
    d = x[j] - x[i]
    return d if residual is None else d + (residual[j] - residual[i])


def enable(state, position=None):
    """``state`` with compensated positions (zero residuals, particles and walls).

    ``position`` (optional, the exact positions in float64, e.g. the array the
    state was created from) sets each residual to what the state's rounding of
    it left out, so that the scene starts at those positions to ~eps^2 |x|.
    """
    if state.cell is not None:
        raise ValueError("compensated positions are not supported in a periodic cell (its coordinates stay inside the cell; "
                         "shrink the cell's size in radii or use float64)")
    if state.clumps is not None:
        raise ValueError("compensated positions are not supported with rigid clumps yet; use float64 for a clump scene far from the origin")
    residual = jnp.zeros_like(state.position)
    if position is not None:
        exact = np.asarray(position, np.float64)
        if exact.shape != tuple(state.position.shape):
            raise ValueError(f"position must have the shape of State.position {tuple(state.position.shape)}; got {exact.shape}")
        residual = jnp.asarray(exact - np.asarray(state.position, np.float64), state.position.dtype)
    walls = state.walls
    if walls is not None and walls.point_residual is None:
        walls = walls.replace(point_residual=jnp.zeros_like(walls.point))
    return state.replace(position_residual=residual, walls=walls)


def exact_position(state) -> np.ndarray:
    """The particles' positions x + r in float64 (host-side; x where the state has no residual)."""
    x = np.asarray(state.position, np.float64)
    return x if state.position_residual is None else x + np.asarray(state.position_residual, np.float64)
