"""Quasi-static diagnostics and density scaling (O'Sullivan 2011 §2.4.1, §2.7).

* **Unbalanced-force ratio** (YADE ``unbalancedForce``): the mean magnitude of
  the resultant contact force on a particle over the mean contact-force
  magnitude, ``mean_p |sum_c f_c| / mean_c |f_c|``. It tends to zero in static
  equilibrium; 1e-2 ... 1e-3 is the usual equilibrium criterion.
* **Inertial number** I = gamma_dot d sqrt(rho / p) (GDR MiDi 2004): the ratio
  of the time a grain needs to rearrange under the pressure p to the time of
  the imposed deformation. A test is quasi-static for I < 1e-3; its results
  then do not depend on the loading rate (nor on a density scaling that keeps
  I small).
* **Density scaling**: multiplying every particle's mass and inertia by f
  multiplies the stable time step by sqrt(f) (it scales with sqrt(m/k)) and
  leaves the static forces unchanged; it is legitimate only while the inertial
  number computed with the *scaled* density stays small (O'Sullivan §2.4.1).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

from .._validate import require
from ..contact.geometry import dot


def unbalanced_force_ratio(particle_force: Array, wall_force: Array | None = None) -> Array:
    """mean_p |sum_c f_c| / mean_c |f_c| from per-slot contact forces (N, K, dim) (and (N, W, dim))."""
    net = jnp.sum(particle_force, axis=1)
    mags = jnp.sqrt(dot(particle_force, particle_force))
    count = jnp.sum(mags > 0)
    total = jnp.sum(mags)
    if wall_force is not None:
        net = net + jnp.sum(wall_force, axis=1)
        wm = jnp.sqrt(dot(wall_force, wall_force))
        count, total = count + jnp.sum(wm > 0), total + jnp.sum(wm)
    mean_contact = total / jnp.maximum(count, 1)
    return jnp.mean(jnp.sqrt(dot(net, net))) / jnp.maximum(mean_contact, jnp.finfo(net.dtype).tiny)


def inertial_number(shear_rate, diameter, density, pressure):
    """I = gamma_dot d sqrt(rho / p) (works on arrays; p <= 0 gives inf)."""
    p = np.asarray(pressure, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(p > 0, np.abs(shear_rate) * diameter * np.sqrt(density / np.where(p > 0, p, 1.0)), np.inf)


def shear_rate(velocity_gradient: Array) -> Array:
    """gamma_dot = largest minus smallest principal strain rate of sym(L) (the engineering shear rate)."""
    d = 0.5 * (velocity_gradient + jnp.swapaxes(velocity_gradient, -1, -2))
    e = jnp.linalg.eigvalsh(d)
    return e[..., -1] - e[..., 0]


def scale_density(state, factor: float):
    """The state with every mass and moment of inertia multiplied by ``factor`` (> 0)."""
    require("factor", factor, lambda f: (f > 0) & np.isfinite(f), "finite and > 0")
    return state.replace(mass=state.mass * factor, inertia=state.inertia * factor)


def particle_density(state) -> float:
    """The (possibly scaled) density the dynamics sees: total mass / total sphere volume.

    (A 2D particle is a sphere moving in the plane unless ``State.create(thickness=...)``
    made it a disk; for disks this is the density times 3t/(4R), a nominal value.)
    """
    r = np.asarray(state.radius)
    return float(np.sum(np.asarray(state.mass)) / np.sum(4.0 / 3.0 * np.pi * r**3))
