"""Time-step limits: critical step, Rayleigh step, Hertz contact duration.

Central-difference (velocity Verlet) integration of an oscillator of stiffness
k and mass m is stable only for dt < 2/omega = 2 sqrt(m/k) (O'Sullivan 2011
§2.4, eq. 2.23); with a dashpot of damping ratio zeta the limit shrinks to
dt < (2/omega)(sqrt(1 + zeta^2) - zeta) (Belytschko & Hughes 1983).

For a Hertz contact the stiffness grows with the overlap. jaxdem takes the
tangent stiffness dF/d(delta) = 2 E* sqrt(R* delta) at a reference overlap
delta = 0.1 R* -- the largest overlap a meaningful DEM run reaches -- as the
stiffness that sets the stable limit; the Rayleigh step and the contact
duration are the usual references for choosing dt well below it.
"""

from __future__ import annotations

import numpy as np

from .contact.normal import Hertz, LinearSpringDashpot, Thornton

REFERENCE_OVERLAP = 0.1  # delta / R* at which the Hertz stiffness sets the stable limit


def critical_step(mass, stiffness, damping_ratio=0.0):
    """Stability limit of central differences for one spring: (2/omega)(sqrt(1+zeta^2)-zeta)."""
    omega = np.sqrt(np.asarray(stiffness) / np.asarray(mass))
    z = np.asarray(damping_ratio)
    return 2.0 / omega * (np.sqrt(1.0 + z**2) - z)


def rayleigh_step(radius, density, young, poisson):
    """Rayleigh-wave time step t_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766), G = E/(2(1+nu)).

    References: Y. Li, Y. Xu, C. Thornton (2005) Powder Technol. 160:219-228.
    """
    shear = np.asarray(young) / (2.0 * (1.0 + np.asarray(poisson)))
    return np.pi * np.asarray(radius) * np.sqrt(np.asarray(density) / shear) / (0.1631 * np.asarray(poisson) + 0.8766)


def hertz_contact_time(mass, radius, young, speed):
    """Duration of an undamped Hertz impact: 2.868 (m*^2 / (R* E*^2 v))^{1/5} (Johnson 1985)."""
    return 2.868 * (np.asarray(mass) ** 2 / (np.asarray(radius) * np.asarray(young) ** 2 * np.asarray(speed))) ** 0.2


def hertz_max_overlap(mass, radius, young, speed):
    """Maximum overlap of an undamped Hertz impact: (15 m* v^2 / (16 E* sqrt(R*)))^{2/5}."""
    return (15.0 * np.asarray(mass) * np.asarray(speed) ** 2 / (16.0 * np.asarray(young) * np.sqrt(np.asarray(radius)))) ** 0.4


def hertz_max_force(mass, radius, young, speed):
    """Maximum force of an undamped Hertz impact: 4/3 E* sqrt(R*) delta_max^{3/2}."""
    d = hertz_max_overlap(mass, radius, young, speed)
    return 4.0 / 3.0 * np.asarray(young) * np.sqrt(np.asarray(radius)) * d**1.5


def _worst_pairs(system, state):
    """Effective (m*, R*, E*, e) of the stiffest/lightest contact kinds in the scene."""
    mats = system.materials
    m = np.asarray(state.mass)
    r = np.asarray(state.radius)
    mat = np.asarray(state.material)
    kinds = []
    used = np.unique(mat)
    for a in used:
        for b in used:
            if len(m) < 2:
                break  # a single particle has no particle-particle contacts
            pm = mats.pair(a, b)
            m_a, m_b = m[mat == a].min(), m[mat == b].min()
            r_a, r_b = r[mat == a].min(), r[mat == b].min()
            kinds.append((m_a * m_b / (m_a + m_b), r_a * r_b / (r_a + r_b), float(pm.young), float(pm.restitution)))
    if state.walls is not None:
        for w in np.unique(np.asarray(state.walls.material)):
            for a in used:
                pm = mats.pair(a, w)
                kinds.append((m[mat == a].min(), r[mat == a].min(), float(pm.young), float(pm.restitution)))
    return kinds


def stable_step(system, state) -> float:
    """Largest stable dt for the scene's contact law (see module docstring)."""
    normal = system.model.normal
    limits = []
    for m_eff, r_eff, young, e in _worst_pairs(system, state):
        log_e = np.log(e)
        zeta = -log_e / np.sqrt(np.pi**2 + log_e**2)
        if isinstance(normal, LinearSpringDashpot):
            k = float(np.max(np.asarray(normal.stiffness)))
        elif isinstance(normal, (Hertz, Thornton)):  # Thornton's stiffness never exceeds Hertz's at the same overlap
            k = 2.0 * young * np.sqrt(r_eff * REFERENCE_OVERLAP * r_eff)
        else:  # pragma: no cover - new laws must say how stiff they are
            raise TypeError(f"no stable-step rule for {type(normal).__name__}")
        limits.append(float(critical_step(m_eff, k, zeta)))
    return min(limits)


def recommended_step(system, state, fraction: float = 0.2) -> float:
    """A dt for the scene: ``fraction`` of the Rayleigh step (Hertz) or of the critical step (linear).

    LIGGGHTS warns above 0.2 t_R; 0.1-0.2 is common practice. The accuracy
    bought by smaller fractions is measured in ``docs/accuracy.md``.
    """
    if isinstance(system.model.normal, (Hertz, Thornton)):
        mats = system.materials
        mat = np.asarray(state.material)
        r = np.asarray(state.radius)
        steps = [
            float(rayleigh_step(r[mat == a].min(), mats.density[a], mats.young[a], mats.poisson[a])) for a in np.unique(mat)
        ]
        return fraction * min(min(steps), stable_step(system, state))
    return fraction * stable_step(system, state)


def check_step(dt: float, system, state) -> None:
    """Refuse a dt at or above the stable limit, naming the limit."""
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be finite and > 0 s; got {dt!r}")
    limit = stable_step(system, state)
    if dt >= limit:
        law = type(system.model.normal).__name__
        rule = "2 sqrt(m*/k_n)(sqrt(1+zeta^2)-zeta)" + (
            f" with k_n = 2E* sqrt(R* delta) at delta = {REFERENCE_OVERLAP} R*" if law in ("Hertz", "Thornton") else ""
        )
        raise ValueError(
            f"dt = {dt:.4g} s is above the stable limit {limit:.4g} s of central-difference integration "
            f"for this scene ({law}: {rule}); use dt <= {0.2 * limit:.4g} s, e.g. jaxdem.recommended_step(...)"
        )
