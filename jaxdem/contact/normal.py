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
import numpy as np
from jax import Array

from .._pytree import pytree_dataclass, static_field
from .._validate import require
from ..materials import PairMaterial
from .geometry import OVERLAP_FLOOR, Contact, clamped_overlap, dot


class NormalForce(NamedTuple):
    elastic: Array  # () elastic (spring) force magnitude [N]
    total: Array  # () spring + dashpot, after the end-of-contact rule [N]
    energy: Array  # () elastic energy stored in the spring [J]
    stiffness: Array  # () tangent stiffness dF_el/d(delta) [N/m]
    dashpot: Array | None = None  # () the dashpot's coefficient gamma_n (F_total = F_el + gamma_n d(delta)/dt before the end-of-contact rule) [N s/m]; None: none


def damping_ratio(restitution: Array) -> Array:
    """Damping ratio zeta of a linear oscillator rebounding with restitution e.

    e = exp(-pi zeta / sqrt(1 - zeta^2))  <=>  zeta = -ln e / sqrt(pi^2 + ln^2 e)
    """
    log_e = jnp.log(restitution)
    return -log_e / jnp.sqrt(jnp.pi**2 + log_e**2)


def _finish(elastic, damping, energy, stiffness, active, clip: bool, dashpot=None) -> NormalForce:
    total = elastic + damping
    if clip:
        total = jnp.maximum(total, 0.0)
    zero = jnp.zeros_like(total)
    # the stiffness is left unmasked (finite everywhere) so that laws built on it
    # keep finite gradients off contact; every force and energy is masked.
    return NormalForce(jnp.where(active, elastic, zero), jnp.where(active, total, zero), jnp.where(active, energy, zero), stiffness, dashpot)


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

    def validate(self) -> None:
        require("LinearSpringDashpot.stiffness", self.stiffness, lambda k: (k > 0) & np.isfinite(k), "finite and > 0 N/m")

    def history_width(self, dim: int) -> int:
        return 0

    def __call__(self, c: Contact, mat: PairMaterial) -> NormalForce:
        k = jnp.asarray(self.stiffness)
        delta = jnp.maximum(c.overlap, 0.0)
        rate = dot(c.velocity, c.normal)
        gamma = 2.0 * damping_ratio(mat.restitution) * jnp.sqrt(k * c.mass)
        return _finish(k * delta, gamma * rate, 0.5 * k * delta**2, k * jnp.ones_like(delta), c.active, self.clip_tensile, gamma)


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
        rate = dot(c.velocity, c.normal)
        elastic = (2.0 / 3.0) * s_n * delta
        energy = (4.0 / 15.0) * s_n * delta**2
        return _finish(elastic, gamma * rate, energy, s_n, c.active, self.clip_tensile, gamma)


def _hertz(young, radius, delta):
    """Hertz force, energy and tangent stiffness for curvature radius ``radius`` at overlap ``delta``."""
    root = jnp.sqrt(radius * delta)
    return (4.0 / 3.0) * young * root * delta, (8.0 / 15.0) * young * root * delta**2, 2.0 * young * root


@pytree_dataclass
class Thornton:
    """Thornton (1997) elastic-perfectly plastic normal contact (O'Sullivan 2011 §3.6.3).

    Hertz until the contact pressure reaches the limiting pressure p_y, at

        delta_y = (pi p_y / (2 E*))^2 R*,   F_y = 4/3 E* sqrt(R*) delta_y^{3/2};

    beyond it the pressure is capped at p_y over the plastic part of the
    contact area, so the force grows linearly:

        F = F_y + pi p_y R* (delta - delta_y).

    Unloading (and elastic reloading) from the largest overlap delta_max,
    F_max is Hertzian with an enlarged radius R_p and a permanent overlap delta_p:

        F = 4/3 E* sqrt(R_p) (delta - delta_p)^{3/2},
        R_p = 4 E* / (3 F_max) ((2 F_max + F_y) / (2 pi p_y))^{3/2},
        delta_p = delta_max - (3 F_max / (4 E* sqrt(R_p)))^{2/3}.

    The force vanishes for delta < delta_p: a plastic impact separates before
    the overlap closes. There is no dashpot: the loss is the plastic work, so
    the restitution falls with the impact speed v as (Thornton 1997, eq. 28)

        e = (6 sqrt(3)/5)^{1/2} [1 - (v_y/v)^2 / 6]^{1/2}
            [(v_y/v) / ((v_y/v) + 2 sqrt(6/5 - (v_y/v)^2/5))]^{1/4}    (v > v_y),

    e = 1 below the yield speed v_y = (16/15 E* sqrt(R*) delta_y^{5/2} / m*)^{1/2}
    (1.56 (p_y^5 / (E*^4 rho))^{1/2} for a sphere on a rigid wall). The
    restitution of the materials table is not used.

    The largest overlap is the law's history (one entry per contact slot),
    dropped when the contact opens. The stored elastic energy is that of the
    unloading curve, 8/15 E* sqrt(R_p) (delta - delta_p)^{5/2}.

    Attributes:
      yield_pressure: p_y [Pa], finite and > 0, an array leaf.

    References:
      C. Thornton (1997) J. Appl. Mech. 64:383-386.
      C. Thornton, Z. Ning (1998) Powder Technol. 99:154-162.
    """

    yield_pressure: Array

    def validate(self) -> None:
        require("Thornton.yield_pressure", self.yield_pressure, lambda p: (p > 0) & np.isfinite(p), "finite and > 0 Pa")

    def history_width(self, dim: int) -> int:
        return 1

    def yield_overlap(self, c: Contact, mat: PairMaterial) -> Array:
        return (jnp.pi * jnp.asarray(self.yield_pressure) / (2.0 * mat.young)) ** 2 * c.radius

    def next_history(self, c: Contact, mat: PairMaterial, history: Array) -> Array:
        """The largest overlap of the contact so far (zero once it opens)."""
        return jnp.where(c.active, jnp.maximum(history[..., 0], clamped_overlap(c)), 0.0)[..., None]

    def __call__(self, c: Contact, mat: PairMaterial, history: Array | None = None) -> NormalForce:
        p_y = jnp.asarray(self.yield_pressure)
        e, r = mat.young, c.radius
        delta = clamped_overlap(c)
        peak = delta if history is None else jnp.maximum(history[..., 0], delta)
        d_y = self.yield_overlap(c, mat)
        f_y = _hertz(e, r, d_y)[0]
        f_max = f_y + jnp.pi * p_y * r * jnp.maximum(peak - d_y, 0.0)
        r_p = 4.0 * e / (3.0 * f_max) * ((2.0 * f_max + f_y) / (2.0 * jnp.pi * p_y)) ** 1.5
        d_p = peak - (3.0 * f_max / (4.0 * e * jnp.sqrt(r_p))) ** (2.0 / 3.0)
        elastic = _hertz(e, r, delta)
        plastic = _hertz(e, r_p, jnp.maximum(delta - d_p, OVERLAP_FLOOR * r))
        yielded = peak > d_y
        force, energy, stiffness = (jnp.where(yielded, p, q) for p, q in zip(plastic, elastic))
        return _finish(force, jnp.zeros_like(force), energy, stiffness, c.active, False)
