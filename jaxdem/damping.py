"""Numerical damping for quasi-static simulations (O'Sullivan 2011 §2.7).

Both are optional ``System(damping=...)`` fields applied to the resultant
force and torque on every particle after the contact and body forces are
summed (so they act on the half-step velocity, as in YADE's
``NewtonIntegrator`` and PFC). They are *not* contact dissipation: use them
to reach equilibrium or to run a quasi-static test, and report the
unbalanced-force ratio and the inertial number (:mod:`jaxdem.lab.quasistatic`)
to show the damping did not set the result. A run with damping cannot track
the energy ledger (the damping work is not booked).

* :class:`LocalDamping` -- Cundall's local non-viscous damping, per component,

      F_d = -alpha |F| sign(v),

  which removes a fixed fraction of the work of the out-of-balance force
  independently of the velocity magnitude (PFC's default alpha = 0.7;
  YADE ``NewtonIntegrator.damping`` typically 0.2-0.4);
* :class:`ViscousDamping` -- global (mass-proportional) viscous damping,

      F_d = -c m v,   T_d = -c I w,

  with c [1/s]; c = 2 zeta omega damps a mode of angular frequency omega with
  damping ratio zeta (O'Sullivan eq. 2.29). It damps rigid-body motion too,
  so it also slows a free fall: prefer local damping for settling.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ._pytree import pytree_dataclass


@pytree_dataclass
class LocalDamping:
    """Cundall local non-viscous damping, F_d = -alpha |F| sign(v) per component.

    Attributes:
      coefficient: alpha in [0, 1), an array leaf.
    """

    coefficient: Array = 0.7

    def __call__(self, force: Array, torque: Array, velocity: Array, angular_velocity: Array, mass: Array, inertia: Array):
        a = jnp.asarray(self.coefficient)
        force = force - a * jnp.abs(force) * jnp.sign(velocity)
        if torque.shape[-1]:
            torque = torque - a * jnp.abs(torque) * jnp.sign(angular_velocity)
        return force, torque


@pytree_dataclass
class ViscousDamping:
    """Global viscous damping, F_d = -c m v and T_d = -c I w.

    Attributes:
      rate: c [1/s], an array leaf.
    """

    rate: Array

    def __call__(self, force: Array, torque: Array, velocity: Array, angular_velocity: Array, mass: Array, inertia: Array):
        c = jnp.asarray(self.rate)
        force = force - c * mass[:, None] * velocity
        if torque.shape[-1]:
            torque = torque - c * inertia[:, None] * angular_velocity
        return force, torque


def validate(damping) -> None:
    """Refuse coefficients outside their admissible ranges (concrete values only)."""
    from ._validate import require

    if isinstance(damping, LocalDamping):
        require("LocalDamping.coefficient", damping.coefficient, lambda a: (a >= 0) & (a < 1), "in [0, 1)")
    elif isinstance(damping, ViscousDamping):
        require("ViscousDamping.rate", damping.rate, lambda c: (c >= 0) & (c < float("inf")), "finite and >= 0 1/s")
    elif damping is not None:
        raise TypeError(f"System.damping must be LocalDamping, ViscousDamping or None; got {type(damping).__name__}")
