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

Besides the normal spring, :func:`stable_step` takes the smallest limit of the
other springs a scene has (each an oscillator of its own, the stiffness on the
mass or inertia it moves):

* a linear tangential spring (:class:`LinearCoulomb`, k_t = ratio x the normal law's stiffness above)
  while it sticks: it moves both centres and spins both spheres, so its mass is
  m_t = 1 / (1/m_i + 1/m_j + R_i^2/I_i + R_j^2/I_j) = m*/3.5 for two solid
  spheres (m*/3 for disks; a wall: drop the j terms), its dashpot at
  zeta sqrt(m*/m_t);
* a sticking Mindlin spring (:class:`Mindlin`, :class:`MindlinDeresiewicz`'s
  no-slip slope) k_t = 8 G* sqrt(R* delta) at the same reference overlap, on m_t,
  its dashpot (Mindlin's gamma_t = 2 sqrt(5/6) |beta| sqrt(k_t m*)) at
  sqrt(5/6) |beta| sqrt(m*/m_t). At equal overlap k_t / k_n = 4 G*/E* =
  2(1 - nu)/(2 - nu) for like materials (0.82 at nu = 0.3): the spring is softer,
  but it moves the lighter m_t = m*/3.5, so its mode is the faster one, and this
  limit is 0.59x the normal one undamped, 0.51x at e = 0.5, 0.47x at 0.3, 0.42x
  at 0.1 (nu = 0.3). Until the twenty-third session it was left
  out, on the argument that the reference overlap covers it; that held only up to
  delta ~ 0.012 R*: a sticking sphere resting at delta = 0.02 R* went unstable at
  0.9x the old limit (its spin grew 100x, then the slider saturated), at
  0.05 R* at 0.75x.
* a rolling spring (:class:`RollingSpring`, :class:`Jiang`): k_r on
  I* = I_i I_j / (I_i + I_j); its dashpot, sized on the rolling inertia I_r
  (each body about the contact point), damps this mode at zeta_r sqrt(I_r / I*),
  up to 1.87 zeta_r for solid spheres (the largest zeta_r of the scene is taken);
* bonds (given the :class:`~jaxdem.bonds.BondState`): axial k_n A in parallel
  with the contact law's normal stiffness on m*, shear k_s A on m_t, bending
  k_n I_b and twisting k_s J on I* (parallel bonds; contact bonds: k_n, k_s), per bond.

All of these limits are for one contact: in a packing a
particle's z contacts act in parallel and its modes are stiffer (a compressed
FCC lattice at 0.2 t_R grows a spin mode, docs/design.md), which is what the
0.1-0.2 fractions of :func:`recommended_step` are for.
"""

from __future__ import annotations

import numpy as np

from .contact.normal import Hertz, LinearSpringDashpot, Thornton
from .contact.normal import damping_ratio as restitution_damping_ratio
from .contact.rolling import Jiang, RollingSpring
from .contact.tangential import LinearCoulomb, Mindlin, MindlinDeresiewicz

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
    """Effective (m*, R*, E*, G*, e, I*, m_t, q) of the stiffest/lightest contact kinds in the scene.

    I* is the effective inertia of the two spins, m_t the mass a sticking tangential
    spring moves (both centres and both spins; a wall is rigid and fixed), q the
    largest 1 + m R^2 / I of the two bodies (7/2 for solid spheres), which bounds the
    rolling dashpot's inertia over I*: I_r / I* <= q (:mod:`jaxdem.contact.rolling`).
    """
    mats = system.materials
    m = np.asarray(state.mass)
    r = np.asarray(state.radius)
    inertia = np.asarray(state.inertia)
    mat = np.asarray(state.material)
    kinds = []
    used = np.unique(mat)

    def lightest(a):
        sel = mat == a
        return m[sel].min(), r[sel].min(), inertia[sel].min(), (r[sel] ** 2 / inertia[sel]).max(), (1.0 + m[sel] * r[sel] ** 2 / inertia[sel]).max()

    for a in used:
        for b in used:
            if len(m) < 2:
                break  # a single particle has no particle-particle contacts
            pm = mats.pair(a, b)
            (m_a, r_a, i_a, s_a, q_a), (m_b, r_b, i_b, s_b, q_b) = lightest(a), lightest(b)
            kinds.append((m_a * m_b / (m_a + m_b), r_a * r_b / (r_a + r_b), float(pm.young), float(pm.shear), float(pm.restitution),
                          i_a * i_b / (i_a + i_b), 1.0 / (1.0 / m_a + 1.0 / m_b + s_a + s_b), max(q_a, q_b)))
    if state.walls is not None:
        for w in np.unique(np.asarray(state.walls.material)):
            for a in used:
                pm = mats.pair(a, w)
                m_a, r_a, i_a, s_a, q_a = lightest(a)
                kinds.append((m_a, r_a, float(pm.young), float(pm.shear), float(pm.restitution), i_a, 1.0 / (1.0 / m_a + s_a), q_a))
    return kinds


def _normal_stiffness(normal, young, r_eff) -> float:
    if isinstance(normal, LinearSpringDashpot):
        return float(np.max(np.asarray(normal.stiffness)))
    if isinstance(normal, (Hertz, Thornton)):  # Thornton's stiffness never exceeds Hertz's at the same overlap
        return float(2.0 * young * np.sqrt(r_eff * REFERENCE_OVERLAP * r_eff))
    raise TypeError(f"no stable-step rule for {type(normal).__name__}")  # pragma: no cover - new laws must say how stiff they are


def _rolling_stiffness_ratio(rolling):
    """beta in k_r = beta k_n R*^2 of a rolling spring (None: no rolling spring), and its damping ratio."""
    if isinstance(rolling, RollingSpring):
        beta = 2.25 * np.asarray(rolling.friction) ** 2 if rolling.stiffness_ratio is None else np.asarray(rolling.stiffness_ratio)
        return float(np.max(beta)), float(np.max(np.asarray(rolling.damping)))
    if isinstance(rolling, Jiang):
        return float(np.max(np.asarray(rolling.shape_factor) ** 2 / 3.0)), float(np.max(np.asarray(rolling.damping)))
    return None, 0.0


def stable_step(system, state, bonds=None) -> float:
    """Largest stable dt for the scene's springs (normal, and tangential, rolling and bond springs; see module docstring).

    ``bonds``: the :class:`~jaxdem.bonds.BondState` of a system with a bond law.
    """
    return limiting_spring(system, state, bonds)[0]


def limiting_spring(system, state, bonds=None) -> tuple[float, str]:
    """``(stable_step, rule)``: the smallest critical step of the scene's springs and the spring and rule that
    give it (``"Mindlin: 2 sqrt(m_t/k_t)..."``; the law's name comes first)."""
    return min(_limits(system, state, bonds), default=_NO_CONTACT)


#: the limit of a scene in which no contact can form (one particle, no walls): none
_NO_CONTACT = (float("inf"), "no contact can form")


#: the springs of a scene by kind: a contact's own (normal, tangential), and the rolling and bond springs
SPRING_KINDS = ("contact", "rolling", "bond")


def _limits(system, state, bonds=None, kinds=SPRING_KINDS) -> list[tuple[float, str]]:
    """(critical step, the spring and rule that give it) for each spring of the scene of the given ``kinds``."""
    model = system.model
    normal = type(model.normal).__name__
    rule = "2 sqrt(m*/k_n)(sqrt(1+zeta^2)-zeta)" + (
        f" with k_n = 2E* sqrt(R* delta) at delta = {REFERENCE_OVERLAP} R*" if normal in ("Hertz", "Thornton") else "")
    limits = []
    beta, zeta_r = _rolling_stiffness_ratio(model.rolling)
    tangential = model.tangential
    k_contact = 0.0
    for m_eff, r_eff, young, shear, e, i_eff, m_t, q in _worst_pairs(system, state):
        k = _normal_stiffness(model.normal, young, r_eff)
        k_contact = max(k_contact, k)
        zeta = float(restitution_damping_ratio(e))
        if "contact" in kinds:
            limits.append((float(critical_step(m_eff, k, zeta)), f"{normal}: {rule}"))
            if tangential is not None:
                limits.append(_tangential_limit(tangential, k, shear, r_eff, zeta, m_eff, m_t))
        if beta is not None and "rolling" in kinds:
            # the dashpot 2 zeta_r sqrt(k_r I_r) damps the spin mode of inertia I* at zeta_r sqrt(I_r / I*) <= zeta_r sqrt(q)
            limits.append((float(critical_step(i_eff, beta * k * r_eff**2, zeta_r * np.sqrt(q))),
                           f"{type(model.rolling).__name__}: 2 sqrt(I*/k_r)(sqrt(1+zeta^2)-zeta), k_r = beta k_n R*^2, "
                           "zeta = zeta_r sqrt(I_r/I*)"))
    if bonds is not None and system.bonds is not None and bonds.count and "bond" in kinds:
        limits.append((_bond_step(system.bonds, bonds, state, k_contact),
                       f"{type(system.bonds).__name__}: the stiffest bond spring (axial, shear, bending, twisting) on its mass or inertia"))
    return limits


def _tangential_limit(law, k_n: float, shear: float, r_eff: float, zeta: float, m_eff: float, m_t: float) -> tuple[float, str]:
    """Critical step of a sticking tangential spring on m_t (it moves both centres and spins both bodies).

    ``k_n`` is the normal stiffness the normal limit uses, ``zeta`` the normal damping ratio from the
    restitution (|beta| of Mindlin's dashpot).
    """
    mass_rule = "m_t = 1/(1/m_i + 1/m_j + R_i^2/I_i + R_j^2/I_j)"
    if isinstance(law, LinearCoulomb):
        k_t = float(np.max(np.asarray(law.stiffness_ratio))) * k_n
        # the dashpot gamma_t = 2 zeta sqrt(k_t m*) damps the mode of mass m_t at zeta sqrt(m*/m_t)
        zeta_t = zeta * np.sqrt(m_eff / m_t) if law.damped else 0.0
        return (float(critical_step(m_t, k_t, zeta_t)),
                f"LinearCoulomb: 2 sqrt(m_t/k_t)(sqrt(1+zeta_t^2)-zeta_t), k_t = stiffness_ratio k_n, {mass_rule}")
    if isinstance(law, (Mindlin, MindlinDeresiewicz)):
        k_t = 8.0 * shear * np.sqrt(r_eff * REFERENCE_OVERLAP * r_eff)
        # Mindlin's dashpot 2 sqrt(5/6) |beta| sqrt(k_t m*) damps the mode of mass m_t at sqrt(5/6) |beta| sqrt(m*/m_t)
        damped = isinstance(law, Mindlin) and law.damped
        zeta_t = np.sqrt(5.0 / 6.0) * zeta * np.sqrt(m_eff / m_t) if damped else 0.0
        return (float(critical_step(m_t, k_t, zeta_t)),
                f"{type(law).__name__}: 2 sqrt(m_t/k_t)(sqrt(1+zeta_t^2)-zeta_t), k_t = 8 G* sqrt(R* delta) "
                f"at delta = {REFERENCE_OVERLAP} R* (sticking), {mass_rule}")
    raise TypeError(f"no stable-step rule for {type(law).__name__}")  # pragma: no cover - new laws must say how stiff they are


def _bond_step(law, bonds, state, k_contact: float) -> float:
    """The smallest critical step of the bonds' axial, shear, bending and twisting springs (one per bond)."""
    pairs = np.asarray(bonds.pairs)
    i, j = pairs[:, 0], pairs[:, 1]
    m, r, inertia = np.asarray(state.mass), np.asarray(state.radius), np.asarray(state.inertia)
    m_eff = m[i] * m[j] / (m[i] + m[j])
    i_eff = inertia[i] * inertia[j] / (inertia[i] + inertia[j])
    m_t = 1.0 / (1.0 / m[i] + 1.0 / m[j] + r[i] ** 2 / inertia[i] + r[j] ** 2 / inertia[j])
    _, area, bending, polar = (np.asarray(a) for a in law.section(r[i], r[j], state.dim))
    kn, ks = float(np.max(np.asarray(law.normal_stiffness))), float(np.max(np.asarray(law.shear_stiffness)))
    steps = [critical_step(m_eff, kn * area + k_contact), critical_step(m_t, ks * area)]
    if law.moments:
        steps.append(critical_step(i_eff, kn * bending))
        if state.dim == 3:
            steps.append(critical_step(i_eff, ks * polar))
    return float(min(np.min(s) for s in steps))


def recommended_step(system, state, fraction: float = 0.2, bonds=None) -> float:
    """A dt for the scene: ``fraction`` of the Rayleigh step (Hertz) or of the critical step (linear).

    LIGGGHTS warns above 0.2 t_R; 0.1-0.2 is common practice. For a Hertz scene the
    step is also kept to at most half the limit of a contact's own springs (a
    Hertz-Mindlin contact's sticking tangential spring sets it at 0.3-0.6 t_R,
    lower for strong damping and against walls, so 0.2 t_R is 0.35-0.65 of it) and
    to ``fraction`` of the rolling and bond springs' limits, as in a linear scene.
    All of these limits are for one contact: a packing's particles have several in
    parallel (module doc). The accuracy bought by smaller fractions is measured in
    ``docs/accuracy.md``.
    """
    if isinstance(system.model.normal, (Hertz, Thornton)):
        mats = system.materials
        mat = np.asarray(state.material)
        r = np.asarray(state.radius)
        steps = [
            float(rayleigh_step(r[mat == a].min(), mats.density[a], mats.young[a], mats.poisson[a])) for a in np.unique(mat)
        ]
        contact = min(_limits(system, state, bonds, ("contact",)), default=_NO_CONTACT)[0]
        others = min(_limits(system, state, bonds, ("rolling", "bond")), default=_NO_CONTACT)[0]
        return min(fraction * min(steps), 0.5 * contact, fraction * others)
    step = fraction * stable_step(system, state, bonds)
    if not np.isfinite(step):
        raise ValueError("no contact can form in this scene (a single particle and no walls), so no spring sets a time step: "
                         "give dt explicitly")
    return step


def check_step(dt: float, system, state, bonds=None) -> None:
    """Refuse a dt at or above the stable limit, naming the limit."""
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be finite and > 0 s; got {dt!r}")
    limit, rule = limiting_spring(system, state, bonds)
    if dt >= limit:
        raise ValueError(
            f"dt = {dt:.4g} s is above the stable limit {limit:.4g} s of central-difference integration "
            f"for this scene ({rule}); use a dt well below it, e.g. jaxdem.recommended_step(...) = "
            f"{recommended_step(system, state, bonds=bonds):.4g} s"
        )
