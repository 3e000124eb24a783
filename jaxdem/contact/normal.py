"""Normal contact laws: elastic spring plus restitution-based viscous dashpot.

Each law maps one :class:`~jaxdem.contact.geometry.Contact` and its
:class:`~jaxdem.materials.PairMaterial` to a :class:`NormalForce`. The force
on body i is ``-total * n`` (positive ``total`` pushes the bodies apart).

End-of-contact rule (``clip_tensile``): the dashpot opposes separation, so
just before the bodies part the total normal force turns slightly attractive.
By default this tail is kept (as in LIGGGHTS and LAMMPS), which is what makes
the achieved restitution equal the requested e. With ``clip_tensile=True`` the
total force is clipped at zero; the energy the tail would have removed is then
kept and the achieved restitution is higher (measured in
``docs/accuracy.md``: e = 0.3 requested gives about 0.40 for Hertz).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from .._pytree import pytree_dataclass, static_field
from ..materials import PairMaterial
from .geometry import Contact, clamped_overlap


class NormalForce(NamedTuple):
    elastic: Array  # () elastic (spring) force magnitude [N]
    total: Array  # () spring + dashpot, after the end-of-contact rule [N]
    energy: Array  # () elastic energy stored in the spring [J]
    stiffness: Array  # () tangent stiffness dF_el/d(delta) [N/m]


def damping_ratio(restitution: Array) -> Array:
    """Damping ratio zeta of a linear oscillator rebounding with restitution e.

    e = exp(-pi zeta / sqrt(1 - zeta^2))  <=>  zeta = -ln e / sqrt(pi^2 + ln^2 e)
    """
    log_e = jnp.log(restitution)
    return -log_e / jnp.sqrt(jnp.pi**2 + log_e**2)


def _finish(elastic, damping, energy, stiffness, active, clip: bool) -> NormalForce:
    total = elastic + damping
    if clip:
        total = jnp.maximum(total, 0.0)
    zero = jnp.zeros_like(total)
    # the stiffness is left unmasked (finite everywhere) so that laws built on it
    # keep finite gradients off contact; every force and energy is masked.
    return NormalForce(jnp.where(active, elastic, zero), jnp.where(active, total, zero), jnp.where(active, energy, zero), stiffness)


@pytree_dataclass
class LinearSpringDashpot:
    """Linear spring-dashpot (Cundall & Strack 1979; O'Sullivan 2011 §3.5).

        F_n = k_n delta + gamma_n d(delta)/dt,   gamma_n = 2 zeta sqrt(k_n m*),

    with zeta from the restitution coefficient (:func:`damping_ratio`). The
    collision lasts t_c = pi / (omega_0 sqrt(1 - zeta^2)), omega_0 = sqrt(k_n/m*),
    and rebounds with exactly e when the tensile tail is kept.

    Attributes:
      stiffness: k_n [N/m], an array leaf (differentiable).
      clip_tensile: end-of-contact rule (see module docstring).

    References:
      P. A. Cundall, O. D. L. Strack (1979) Geotechnique 29(1):47-65.
    """

    stiffness: Array
    clip_tensile: bool = static_field(default=False)

    def history_width(self, dim: int) -> int:
        return 0

    def __call__(self, c: Contact, mat: PairMaterial) -> NormalForce:
        k = jnp.asarray(self.stiffness)
        delta = jnp.maximum(c.overlap, 0.0)
        rate = jnp.sum(c.velocity * c.normal, axis=-1)
        gamma = 2.0 * damping_ratio(mat.restitution) * jnp.sqrt(k * c.mass)
        return _finish(k * delta, gamma * rate, 0.5 * k * delta**2, k * jnp.ones_like(delta), c.active, self.clip_tensile)


@pytree_dataclass
class Hertz:
    """Hertz normal contact with LIGGGHTS' restitution-based damping.

        F_n = 4/3 E* sqrt(R*) delta^{3/2} + gamma_n d(delta)/dt
        gamma_n = 2 sqrt(5/6) |beta| sqrt(S_n m*),  S_n = 2 E* sqrt(R* delta),
        beta = ln e / sqrt(ln^2 e + pi^2),
        U_n = 8/15 E* sqrt(R*) delta^{5/2}.

    Undamped, a head-on impact at speed v lasts
    t_c = 2.868 (m*^2 / (R* E*^2 v))^{1/5} and reaches
    delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^{2/5} (Johnson 1985, §11.4).

    The restitution is exactly e for every impact speed (with the tensile tail
    kept): in units delta_0 = (m* v^2/k)^{2/5}, t_0 = delta_0/v the motion obeys
    x'' = -x^{3/2} - sqrt(5) |beta| x^{1/4} x', whose rebound speed is e
    (checked against an ODE solve and in ``tests/test_impact.py``).

    In 2D the same sphere formula is used for disks (as LIGGGHTS does).

    References:
      K. L. Johnson (1985) Contact Mechanics, CUP.
      LIGGGHTS-PUBLIC 3.8 ``normal_model_hertz.h``.
    """

    clip_tensile: bool = static_field(default=False)

    def history_width(self, dim: int) -> int:
        return 0

    def __call__(self, c: Contact, mat: PairMaterial) -> NormalForce:
        delta = clamped_overlap(c)
        root = jnp.sqrt(c.radius * delta)
        s_n = 2.0 * mat.young * root
        log_e = jnp.log(mat.restitution)
        beta = log_e / jnp.sqrt(log_e**2 + jnp.pi**2)
        gamma = 2.0 * jnp.sqrt(5.0 / 6.0) * jnp.abs(beta) * jnp.sqrt(s_n * c.mass)
        rate = jnp.sum(c.velocity * c.normal, axis=-1)
        elastic = (2.0 / 3.0) * s_n * delta
        energy = (4.0 / 15.0) * s_n * delta**2
        return _finish(elastic, gamma * rate, energy, s_n, c.active, self.clip_tensile)
