"""Energy bookkeeping: what is stored, what moved, what was dissipated.

    kinetic (translational + rotational) + elastic (normal + tangential springs)
    + gravitational + dissipated  =  initial total + boundary work

The stored terms are functions of the current state: U_n is the exact
potential of the normal spring (8/15 E* sqrt(R*) delta^{5/2} for Hertz,
k delta^2 / 2 linear) and U_t = k_t |xi|^2 / 2. The dissipated terms are
accumulated step by step in :class:`~jaxdem.simulate.Ledger` (``System(track_energy=True)``):

* normal damping: sum of F_dashpot * d(delta)/dt * dt (with the end-of-contact
  rule applied, the dashpot force is what the rule leaves);
* tangential damping: -F_dashpot . v_t dt;
* sliding = (work done on the tangential springs) - U_t. Besides Coulomb
  sliding this includes the (small) energy that a Mindlin spring gains or
  loses when k_t changes with the overlap at fixed xi -- the incremental
  tangential law has no potential, a known property of the model.

Particle pairs appear in both rows of the full neighbour list; their terms
are halved.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import neighbours as nl
from .clump import kinetic_energy as clump_kinetic_energy
from .forces import particle_pairs, wall_pairs


@jax.jit
def energies(system, sim) -> dict:
    """Energy terms [J] of a :class:`~jaxdem.simulate.SimState` (scalars)."""
    state = sim.state
    history = nl.slot_history(nl.pairs_of(sim.neighbours), sim.history)  # per slot, whichever layout the run stores
    un, ut = system.model.stored_energy(*particle_pairs(system, state, sim.neighbours.idx), history)
    un, ut = 0.5 * jnp.sum(un), 0.5 * jnp.sum(ut)  # each pair is in two rows
    if state.walls is not None:
        wall_history = nl.wall_slot_history(nl.walls_of(sim.neighbours), sim.wall_history)
        wn, wt = system.model.stored_energy(*wall_pairs(system, state), wall_history)
        un, ut = un + jnp.sum(wn), ut + jnp.sum(wt)
    out = {
        "kinetic_translational": 0.5 * jnp.sum(state.mass[:, None] * state.velocity**2),
        "kinetic_rotational": 0.5 * jnp.sum(state.inertia[:, None] * state.angular_velocity**2) if system.model.needs_rotation else jnp.zeros(()),
        "normal_elastic": un,
        "tangential_elastic": ut,
        "gravitational": jnp.zeros(()) if system.gravity is None else -jnp.sum(
            jnp.where(state.driven[:, None], 0.0, state.mass[:, None] * system.gravity * state.position)
        ),
    }
    if state.clumps is not None:  # rigid bodies: their own kinetic energy (members' lumped masses give the exact M g . X)
        out["kinetic_translational"], out["kinetic_rotational"] = clump_kinetic_energy(state)
    stored = sum(out.values())
    if sim.ledger is not None:
        normal_damping, tangential_damping, spring_work, boundary_work = sim.ledger.at_whole_step()
        out["normal_damping"] = normal_damping
        out["tangential_damping"] = tangential_damping
        out["sliding"] = spring_work - out["tangential_elastic"]
        out["boundary_work"] = boundary_work
        out["total"] = stored + normal_damping + tangential_damping + out["sliding"] - boundary_work
    else:
        out["total"] = stored
    return out
