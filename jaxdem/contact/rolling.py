"""Rolling and twisting resistance: torques that oppose the relative rotation of two bodies.

Smooth spheres roll too easily to behave like angular sand; real grains
resist rolling through their finite contact width (O'Sullivan 2011 §3.9).
Each law here maps one :class:`~jaxdem.contact.geometry.Contact` (its
relative spin w_i - w_j) and the normal force to a torque on body i; the
mirror contact in row j gives the opposite torque, so angular momentum is
conserved pair by pair (a rolling torque is a pure couple, no force).

Kinematics (both 2D and 3D, written once):

* relative rolling rate u = (w_i - w_j) x n, a vector in the tangent plane
  (|u| is the rate of relative rolling in rad/s; R* u is the rolling velocity
  of Iwashita & Oda 2000 and LIGGGHTS' ``rolling_friction``);
* a tangent "force-like" vector f opposing u becomes the torque M_r = n x f
  (|M_r| = |f|, and M_r opposes the relative spin);
* twisting rate w_n = (w_i - w_j) . n (3D only: a disk cannot twist).

Laws:

* :class:`ConstantTorque` -- the constant directional torque (Ai et al. 2011
  model type A): M_r = -mu_r R* |F_n| u/|u|; no history. LIGGGHTS'
  ``rolling_friction cdt`` is this law with the elastic normal force k_n delta
  instead of |F_n| and u/|w_i - w_j| (twist included) instead of u/|u|.
* :class:`RollingSpring` -- Iwashita & Oda (2000) rolling spring with a
  plastic limit (the elastic-plastic spring-dashpot, Ai et al. 2011 type C,
  close to LIGGGHTS ``rolling_friction epsd``, which takes k_n the secant
  stiffness F_n/delta, 2/3 of the tangent one for Hertz, stores the torque
  rather than the angle and does not cap its dashpot): the rolling angle theta_r accumulates
  u dt, M_r = -k_r theta_r - eta_r u with |M_r| <= mu_r R* |F_n|; the spring
  is the tangential spring-slider mechanism (:func:`~jaxdem.contact.tangential.spring_slider`)
  applied to angles and torques.
* :class:`Jiang` -- Jiang, Yu & Harris (2005): the same spring law with its
  stiffness and limit derived from a contact of finite width B = 2 beta R*
  carrying the normal force: k_r = k_n B^2 / 12, M_lim = |F_n| B / 6.

Twisting (3D, optional ``twisting_friction`` mu_w): the same model type about
n -- a constant torque -mu_w R* |F_n| sign(w_n) n, or a spring on the twist
angle theta_w (stiffness k_r) capped at mu_w R* |F_n|.

History layout (per neighbour slot, declared by :meth:`history_width`):
theta_r (dim,) then, with twisting in 3D, theta_w (1,). ConstantTorque
stores nothing.

Closed forms used by the tests (``tests/test_rolling.py``): a solid sphere
rolling without slip on a plane under a rolling torque mu_r R m g decelerates
at 5/7 mu_r g and stops at t = 7 v_0 / (5 mu_r g); it rocks in the elastic
range of a rolling spring at omega^2 = k_r / (7/5 m R^2); on an incline of
angle theta it stays at rest for tan(theta) <= mu_r and rolls without slip
(rather than slides) for tan(theta) <= 3.5 mu - 2.5 mu_r.

References:
  K. Iwashita, M. Oda (1998) J. Eng. Mech. 124(3):285-292; (2000) Powder Technol. 109:192-205.
  M. J. Jiang, H.-S. Yu, D. Harris (2005) Comput. Geotech. 32:340-357.
  J. Ai, J.-F. Chen, J. M. Rotter, J. Y. Ooi (2011) Powder Technol. 206:269-282.
  O'Sullivan (2011) §3.9.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from .._pytree import pytree_dataclass
from .._validate import require
from ..materials import PairMaterial
from .geometry import Contact, cross, dot, spin_cross
from .normal import NormalForce
from .tangential import _norm, _shrink, spring_slider


class RollingTorque(NamedTuple):
    torque: Array  # (rot,) rolling + twisting torque on i [N m]
    history: Array  # (w,) updated spring angles (theta_r, then theta_w); (0,) without history [rad]
    energy: Array  # () elastic energy of the rolling and twisting springs [J]


def rolling_rate(c: Contact) -> Array:
    """u = (w_i - w_j) x n, (dim,): the relative rolling rate as a tangent vector [rad/s]."""
    return spin_cross(c.spin, c.normal)


def twisting_rate(c: Contact) -> Array:
    """w_n = (w_i - w_j) . n, (): the relative twisting rate (3D) [rad/s]."""
    return dot(c.spin, c.normal)


def _check_coefficient(name: str, value) -> None:
    if value is not None:
        require(name, value, lambda v: (v >= 0) & (v < float("inf")), "finite and >= 0")


def _finish(c: Contact, torque: Array, history: Array, energy: Array) -> RollingTorque:
    zero = jnp.zeros_like(torque)
    return RollingTorque(
        jnp.where(c.active[..., None], torque, zero),
        jnp.where(c.active[..., None], history, jnp.zeros_like(history)),
        jnp.where(c.active, energy, 0.0),
    )


@pytree_dataclass
class ConstantTorque:
    """Constant directional rolling torque (Ai et al. 2011 type A; compare LIGGGHTS ``rolling_friction cdt``, module doc).

        M_r = -mu_r R* |F_n| u / |u|,   u = (w_i - w_j) x n
        M_w = -mu_w R* |F_n| sign(w_n) n            (3D, with ``twisting_friction``)

    No history and no elastic range: a sphere rolling on a plane decelerates
    at 5/7 mu_r g and, once stopped, the torque flips sign every step
    (the small chatter of type-A models, amplitude mu_r R* |F_n| dt / I).

    Attributes:
      friction: mu_r, the rolling resistance coefficient (dimensionless), an array leaf.
      twisting_friction: mu_w, or ``None`` for no twisting resistance.

    References:
      J. Ai et al. (2011) Powder Technol. 206:269-282, model A.
    """

    friction: Array
    twisting_friction: Array | None = None

    def validate(self) -> None:
        _check_coefficient("ConstantTorque.friction", self.friction)
        _check_coefficient("ConstantTorque.twisting_friction", self.twisting_friction)

    def history_width(self, dim: int) -> int:
        return 0

    def __call__(self, c: Contact, mat: PairMaterial, normal: NormalForce, history: Array, dt) -> RollingTorque:
        n = c.normal
        u = rolling_rate(c)
        load = c.radius * jnp.abs(normal.total)
        f = -(jnp.asarray(self.friction) * load)[..., None] * u / _norm(u)[..., None]
        torque = cross(n, f)
        if self.twisting_friction is not None and n.shape[-1] == 3:
            torque = torque - (jnp.asarray(self.twisting_friction) * load * jnp.sign(twisting_rate(c)))[..., None] * n
        return _finish(c, torque, history, jnp.zeros_like(load))


def _spring_torque(c: Contact, normal: NormalForce, history: Array, dt, friction, stiffness_ratio, damping, twisting_friction) -> RollingTorque:
    """Elastic-plastic rolling (and twisting) spring shared by :class:`RollingSpring` and :class:`Jiang`.

    k_r = beta k_n R*^2 (k_n the normal law's tangent stiffness),
    eta_r = 2 zeta_r sqrt(k_r I_r) with 1/I_r = 1/(I_i + m_i a_i^2) + 1/(I_j + m_j a_j^2)
    (each body turning about the contact point; Ai et al. 2011 eq. 13), the same in
    both rows of a pair, so the dashpot torques cancel pair by pair. 7/5 m* a_i^2,
    its value for equal solid spheres, where a contact does not carry I_r.
    """
    n = c.normal
    dim = n.shape[-1]
    friction = jnp.asarray(friction)
    k_r = jnp.asarray(stiffness_ratio) * normal.stiffness * c.radius**2
    inertia = 1.4 * c.mass * c.arm**2 if c.rolling_inertia is None else c.rolling_inertia
    eta = 2.0 * jnp.asarray(damping) * jnp.sqrt(k_r * inertia)
    rolled = spring_slider(c._replace(velocity=rolling_rate(c)), history[..., :dim], k_r, eta, friction * c.radius, normal, dt)
    torque, energy, parts = cross(n, rolled.force), rolled.energy, [rolled.history]
    if twisting_friction is not None and dim == 3:
        theta = history[..., dim] + twisting_rate(c) * dt
        theta = theta * _shrink(jnp.asarray(twisting_friction) * c.radius * jnp.abs(normal.total), k_r * jnp.abs(theta))
        torque = torque - (k_r * theta)[..., None] * n
        energy = energy + 0.5 * k_r * theta**2
        parts.append(theta[..., None])
    return _finish(c, torque, jnp.concatenate(parts, axis=-1), energy)


@pytree_dataclass
class RollingSpring:
    """Iwashita & Oda (2000) rolling spring with a plastic limit (Ai et al. 2011 type C, "EPSD").

        theta_r += u dt (kept in the tangent plane),   u = (w_i - w_j) x n
        M_r = n x f,   f = -k_r theta_r - eta_r u,   |f| <= mu_r R* |F_n|
        k_r = beta k_n R*^2,   eta_r = 2 zeta_r sqrt(k_r I_r)

    At the limit theta_r is rescaled so that k_r |theta_r| = mu_r R* |F_n| (the
    plastic rolling), and the dashpot is off while rolling plastically. A
    sphere rolling on a plane decelerates as under :class:`ConstantTorque`
    but comes to rest without chatter; in the elastic range it rocks at
    omega^2 = k_r / (7/5 m R^2).

    Attributes:
      friction: mu_r (dimensionless), an array leaf.
      stiffness_ratio: beta in k_r = beta k_n R*^2; ``None`` takes Ai et al.'s
        choice beta = 2.25 mu_r^2.
      damping: zeta_r, rolling damping ratio (0: none).
      twisting_friction: mu_w (3D), or ``None`` for no twisting resistance;
        the twist spring has stiffness k_r and limit mu_w R* |F_n|.

    References:
      K. Iwashita, M. Oda (2000) Powder Technol. 109:192-205.
      J. Ai et al. (2011) Powder Technol. 206:269-282, model C.
    """

    friction: Array
    stiffness_ratio: Array | None = None
    damping: Array = 0.0
    twisting_friction: Array | None = None

    def validate(self) -> None:
        for name in ("friction", "stiffness_ratio", "damping", "twisting_friction"):
            _check_coefficient(f"RollingSpring.{name}", getattr(self, name))

    def history_width(self, dim: int) -> int:
        return dim + (1 if dim == 3 and self.twisting_friction is not None else 0)

    def __call__(self, c: Contact, mat: PairMaterial, normal: NormalForce, history: Array, dt) -> RollingTorque:
        beta = 2.25 * jnp.asarray(self.friction) ** 2 if self.stiffness_ratio is None else self.stiffness_ratio
        return _spring_torque(c, normal, history, dt, self.friction, beta, self.damping, self.twisting_friction)


@pytree_dataclass
class Jiang:
    """Jiang, Yu & Harris (2005) rolling resistance from a contact of finite width.

    The normal force is carried by a strip of width B = beta rbar across the
    contact (rbar = 2 R*, the common radius of Jiang et al.), so rotation
    tilts a distribution of springs:

        k_r = k_n B^2 / 12,   |M_r| <= |F_n| B / 6,

    i.e. a :class:`RollingSpring` with stiffness_ratio beta^2 / 3 and
    mu_r = beta / 3 (the rolling spring of Jiang et al. breaks when the
    strip's edge unloads).

    Attributes:
      shape_factor: beta, the contact width over the common radius (an array leaf).
      damping: zeta_r, rolling damping ratio (Jiang et al. use a rolling dashpot).
      twisting_friction: mu_w (3D), or ``None``.

    References:
      M. J. Jiang, H.-S. Yu, D. Harris (2005) Comput. Geotech. 32:340-357.
      O'Sullivan (2011) §3.9.3.
    """

    shape_factor: Array
    damping: Array = 0.0
    twisting_friction: Array | None = None

    def validate(self) -> None:
        for name in ("shape_factor", "damping", "twisting_friction"):
            _check_coefficient(f"Jiang.{name}", getattr(self, name))

    def history_width(self, dim: int) -> int:
        return dim + (1 if dim == 3 and self.twisting_friction is not None else 0)

    def __call__(self, c: Contact, mat: PairMaterial, normal: NormalForce, history: Array, dt) -> RollingTorque:
        beta = jnp.asarray(self.shape_factor)
        return _spring_torque(c, normal, history, dt, beta / 3.0, beta**2 / 3.0, self.damping, self.twisting_friction)
