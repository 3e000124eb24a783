"""Mixed strain/stress control of a periodic cell or a wall box (O'Sullivan 2011 §5.2, §5.6).

A test is a sequence of :class:`Stage`\\ s. In each stage every axis a is
either strain controlled -- its strain rate D_a is imposed -- or stress
controlled: a servo sets D_a from the error between the measured normal
stress and the target (compression positive),

    D_a = clip( alpha (sigma_aa - sigma*_a) / (M_a dt), -D_max, D_max ),

where M_a = d sigma_aa / d(compressive strain) is the sample's current
stiffness in that direction estimated from the contacts, so that alpha is the
fraction of the stress error the affine part of one step would remove (PFC's
servo, G = alpha A / (k_n N_c dt), and YADE's ``PeriTriaxController``; the
book's §5.2). alpha = 0.5 is PFC's choice; the cap D_max keeps the test
quasi-static (check the inertial number).

* **Periodic cell**: D is the diagonal of the cell's velocity gradient L;
  the off-diagonal (shear) components of L are imposed by the stage (simple
  shear: L[0, dim-1] = gamma_dot). The measured stress is the Love-Weber
  stress; M_a = (1/V) sum_c k_n n_a^2 d_a^2 (the affine stiffness).
* **Wall box** (:func:`jaxdem.box_walls`, closed): the upper wall of axis a
  moves with velocity D_a * extent_a along e_a, the lower one stays. The
  measured stress is the boundary stress from the wall forces (the mean of the
  two walls); M_a = extent_a / (2 A_a) * sum_(contacts with the upper wall) k_n
  (only the moving wall responds within a step).

The usual tests as stages (3D; axis 2 = axial, compression positive):

    isotropic compression to p0       stress on all axes, target p0
    drained triaxial                  axial strain rate -rate, lateral stress sigma_c
    oedometric (K0)                   axial strain rate -rate, lateral strain rates 0
    constant volume (undrained)       axial -rate, lateral +rate/2 each (tr L = 0: det h exact)
    simple shear, constant normal     L[0, 2] = gamma_dot, sigma_zz servo, lateral strain 0

(see :mod:`jaxdem.lab.scenes` for ready-made ones).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .._pytree import pytree_dataclass, static_field
from .._validate import require, require_finite
from ..contact.geometry import dot
from ..forces import branch_vectors
from ..simulate import SimState, advance
from .quasistatic import unbalanced_force_ratio
from .stress import (
    boundary_stress,
    box_extent,
    contact_stress_from_branches,
    elastic_force,
    face_areas,
)


@pytree_dataclass
class Stage:
    """Targets of one loading stage.

    Attributes:
      stress_controlled: (dim,) static bools: which axes the servo drives.
      strain_rate: (dim, dim) imposed velocity gradient [1/s]: its diagonal for
        the strain-controlled axes (negative = compression) and, in a cell, its
        upper off-diagonal shear components. The diagonal entries of
        stress-controlled axes are ignored.
      stress: (dim,) target normal stress of the stress-controlled axes [Pa],
        compression positive (others ignored).
      max_rate: cap on |D_a| of the stress-controlled axes [1/s].
      gain: alpha, the servo's relaxation factor in (0, 1].
    """

    stress_controlled: tuple = static_field()
    strain_rate: Array
    stress: Array
    max_rate: Array
    gain: Array = 0.5

    @classmethod
    def create(cls, stress_controlled, strain_rate=None, stress=None, max_rate=1.0, gain=0.5) -> Stage:
        mask = tuple(bool(m) for m in stress_controlled)
        dim = len(mask)
        if dim not in (2, 3):
            raise ValueError(f"Stage.stress_controlled needs one entry per axis (2 or 3); got {stress_controlled}")
        rate = jnp.zeros((dim, dim)) if strain_rate is None else jnp.asarray(strain_rate, dtype=float)
        if rate.ndim == 1:
            rate = jnp.diag(rate)
        if rate.shape != (dim, dim):
            raise ValueError(f"Stage.strain_rate must be (dim,) or (dim, dim) = ({dim}, {dim}); got {rate.shape}")
        require_finite("Stage.strain_rate", rate)  # a NaN rate would surface at the first step as a bad dt
        if np.any(np.tril(np.asarray(rate), -1) != 0):
            raise ValueError("Stage.strain_rate must be upper triangular (L[a, b], a < b, shears axis a along b)")
        try:
            stress = jnp.zeros(dim) if stress is None else jnp.broadcast_to(jnp.asarray(stress, dtype=float), (dim,))
        except (TypeError, ValueError) as err:
            raise ValueError(f"Stage.stress must be a number or one per axis ({dim}); got {stress!r}") from err
        require_finite("Stage.stress", stress)
        require("Stage.stress", np.asarray(stress)[list(mask)], lambda s: np.isfinite(s) & (s > 0), "finite and > 0 Pa on stress-controlled axes")
        require("Stage.max_rate", max_rate, lambda r: np.isfinite(r) & (r > 0), "finite and > 0 1/s")
        require("Stage.gain", gain, lambda g: (g > 0) & (g <= 1), "in (0, 1]")
        return cls(mask, rate, stress, jnp.asarray(max_rate, dtype=float), jnp.asarray(gain, dtype=float))


class Measurement(NamedTuple):
    """What the servo and the records need, measured after every step (all in jit)."""

    stress: Array  # (dim, dim) the test's stress: Love-Weber (cell) or diagonal boundary stress (walls) [Pa]
    servo_stress: Array  # (dim,) the normal stresses the servo drives: as ``stress`` without the dashpot forces
    contact_stress: Array  # (dim, dim) Love-Weber stress (in a wall box with the wall contacts)
    stiffness: Array  # (dim,) M_a [Pa]
    contacts: Array  # () number of particle-particle contacts
    unbalanced: Array  # () unbalanced-force ratio


@pytree_dataclass
class LabState:
    """Carry of a controlled test: the simulation and the latest measurement."""

    sim: SimState
    measurement: Measurement


def measure(state, idx: Array, particle, wall=None, wall_force=None) -> Measurement:
    """Stress, stiffness, contact count and unbalanced ratio from one force evaluation.

    The servo is driven by the *elastic* stress (contact dashpots left out):
    the viscous stress responds to the strain rate within one step, and with
    it in the loop the deadbeat gain alpha / (M dt) makes the rate flip sign
    every step (seen with e = 0.5). At equilibrium both are the same.
    """
    wall_pair = None if wall is None else wall.force
    d = branch_vectors(state, idx)[0]  # gathered once for every stress below
    sigma_c = contact_stress_from_branches(state, d, particle.force, wall_pair)
    active = particle.normal_stiffness > 0
    contacts = jnp.sum(active) // 2
    # a diagnostic only: no derivative (|f| of an empty slot has a 0/0 gradient that would poison grad/jvp)
    unbalanced = unbalanced_force_ratio(*jax.lax.stop_gradient((particle.force, wall_pair)))
    if state.cell is not None:
        # floor sqrt(tiny), not tiny: the derivative of d^4 / d2 divides by d2^2, which must not underflow (padding slots have d = 0)
        d2 = jnp.maximum(dot(d, d), jnp.sqrt(jnp.finfo(d.dtype).tiny))[..., None]
        stiffness = 0.5 * jnp.einsum("nk,nki->i", particle.normal_stiffness, d**4 / d2) / state.cell.volume()
        elastic = jnp.diagonal(contact_stress_from_branches(state, d, elastic_force(particle)))
        return Measurement(sigma_c, elastic, sigma_c, stiffness, contacts, unbalanced)
    walls = state.walls
    upper_k = jnp.sum(wall.normal_stiffness, axis=0)[1::2]  # (dim,) contacts with the upper walls
    # only the moving (upper) wall's contacts respond within the step, and the stress is the mean of both walls
    stiffness = 0.5 * box_extent(walls) / face_areas(walls) * upper_k
    sigma_b = jnp.diag(boundary_stress(walls, wall_force))
    elastic = boundary_stress(walls, -jnp.sum(elastic_force(wall), axis=0))
    return Measurement(sigma_b, elastic, sigma_c, stiffness, contacts, unbalanced)


def servo_rates(stage: Stage, m: Measurement, dt) -> Array:
    """The (dim, dim) velocity gradient for the next step (see module doc)."""
    mask = jnp.asarray(stage.stress_controlled)
    error = m.servo_stress - stage.stress
    tiny = jnp.finfo(error.dtype).tiny
    rate = stage.gain * error / (jnp.maximum(m.stiffness, tiny) * dt)
    rate = jnp.clip(rate, -stage.max_rate, stage.max_rate)
    diag = jnp.where(mask, rate, jnp.diagonal(stage.strain_rate))
    return stage.strain_rate - jnp.diag(jnp.diagonal(stage.strain_rate)) + jnp.diag(diag)


def _apply(state, lg: Array):
    """Put the velocity gradient on the cell, or the wall velocities of a box."""
    if state.cell is not None:
        return state.replace(cell=state.cell.replace(velocity_gradient=lg))
    walls = state.walls
    dim = state.dim
    upper = jnp.diagonal(lg) * box_extent(walls)  # (dim,) velocity of the upper wall of each axis
    velocity = jnp.zeros_like(walls.velocity).at[1::2].set(upper[:, None] * jnp.eye(dim))
    return state.replace(walls=walls.replace(velocity=velocity))


def lab_step(system, stage: Stage, lab: LabState) -> LabState:
    """Servo, then one :func:`jaxdem.simulate.advance`, then measure (pure, jit-able)."""
    lg = servo_rates(stage, lab.measurement, system.dt)
    sim = lab.sim.replace(state=_apply(lab.sim.state, lg))
    sim, inter = advance(system, sim)
    return LabState(sim, measure(sim.state, sim.neighbours.idx, inter.particle, inter.wall, inter.wall_force))


@jax.jit
def start(system, sim: SimState) -> LabState:
    """The measurement of a freshly initialised (or restarted) simulation."""
    from ..forces import interactions
    from ..simulate import slot_history, wall_slot_history

    if system.bonds is not None:
        raise ValueError("System.bonds: the lab's stress (Love-Weber sum over contacts) and its servo do not include bond "
                         "forces yet; a bonded specimen would be measured and controlled wrongly")

    inter = interactions(system, sim.state, sim.neighbours.idx, slot_history(sim), wall_slot_history(sim), 0.0)
    return LabState(sim, measure(sim.state, sim.neighbours.idx, inter.particle, inter.wall, inter.wall_force))


def check_box(walls) -> None:
    """Refuse walls that are not the closed axis-aligned box of :func:`jaxdem.box_walls`."""
    dim = walls.point.shape[1]
    expected = np.concatenate([np.stack([e, -e]) for e in np.eye(dim)])
    if walls.count != 2 * dim or not np.allclose(np.asarray(walls.normal), expected):
        raise ValueError("a servo-controlled wall box needs the 2*dim walls of jaxdem.box_walls(lower, upper) (closed, in that order)")
