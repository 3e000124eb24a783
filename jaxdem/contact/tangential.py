"""Tangential contact laws: a history spring in series with a Coulomb slider.

Both laws share one mechanism (:func:`spring_slider`) and differ only in the
spring stiffness k_t and dashpot gamma_t:

* :class:`LinearCoulomb` -- Cundall & Strack (1979): constant k_t, no dashpot
  unless asked for;
* :class:`Mindlin` -- Mindlin (1949) no-slip stiffness k_t = 8 G* sqrt(R* delta)
  with LIGGGHTS' dashpot gamma_t = 2 sqrt(5/6) |beta| sqrt(k_t m*).

History. Each contact stores the elastic shear displacement xi (a vector in
the tangent plane). Every step:

1. xi is rotated into the current tangent plane: projected, then rescaled to
   its previous length (a rigid rotation of the contact frame leaves the
   spring energy unchanged);
2. xi <- xi + v_t dt, with v_t the tangential part of the relative surface
   velocity (translation and both spins);
3. if k_t |xi| > mu |F_n| the contact slides: xi is rescaled so that
   k_t |xi| = mu |F_n| and F_t = -k_t xi (no dashpot while sliding);
   otherwise F_t = -k_t xi - gamma_t v_t, and if the dashpot pushes |F_t|
   above mu |F_n| both parts are scaled down to the limit -- xi included, so
   the stored spring energy always matches the spring force applied (without
   that, the energy balance of a damped frictional assembly fails by ~1 %).

Convention chosen deliberately (``convention="capped"``, the default): the
history holds the *spring* part only, and the total force never exceeds the
Coulomb limit. LAMMPS' ``gran/hooke/history`` instead folds the dashpot force
into the history on slip, xi = -(F_t)/k_t; in prototypes that made the rebound
spin of an oblique impact converge slowly with dt (2-7 % off at dt = 0.01 t_R)
while the spring-only history converged to 0.05 % (shared/NOTES.md).
LIGGGHTS' ``tangential history`` (``convention="liggghts"``, step for step:
src/tangential_model_history.h) also keeps the spring part and caps it alone,
but adds xi += v_t dt before projecting it (no rescale to its length) and does
not cap the dashpot while sticking, so |F_t| may exceed mu |F_n| by gamma_t |v_t|.
The two converge in dt alike and differ in the rebound spin of a damped oblique
impact by up to 4.6 % (``docs/design.md``). The contact's history is dropped
(reset to zero) as soon as the overlap vanishes (both).

References:
  P. A. Cundall, O. D. L. Strack (1979) Geotechnique 29(1):47-65.
  R. D. Mindlin (1949) J. Appl. Mech. 16:259-268.
  O'Sullivan (2011) §3.7.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from .._pytree import pytree_dataclass, static_field
from .._validate import require
from ..materials import PairMaterial
from .geometry import Contact, clamped_overlap, dot
from .normal import NormalForce, damping_ratio


class TangentialForce(NamedTuple):
    force: Array  # (dim,) tangential force on i [N]
    history: Array  # (dim,) updated elastic shear displacement xi [m]
    energy: Array  # () elastic energy of the tangential spring, k_t |xi|^2 / 2 [J]
    spring_force: Array  # (dim,) spring part of ``force`` [N]
    damping_force: Array  # (dim,) dashpot part of ``force`` [N]
    #: () k_t where the spring sticks (its tangent stiffness), 0 where the contact slides or is open [N/m]; read by
    #: the runner's stable-step alarm (Mindlin-Deresiewicz: its no-slip slope 8 G* a where not in gross slip).
    #: ``None``: a law that does not give one.
    stiffness: Array | None = None
    dashpot: Array | None = None  # () gamma_t where the spring sticks (the dashpot acts), 0 elsewhere [N s/m]


def _tiny(x: Array):
    return jnp.finfo(x.dtype).tiny


def _norm(v: Array) -> Array:
    """|v| with a finite gradient at v = 0 (returns sqrt(tiny) there)."""
    return jnp.sqrt(jnp.maximum(dot(v, v), _tiny(v)))


def _shrink(limit: Array, size: Array) -> Array:
    """min(1, limit / size): the factor that brings ``size`` down to ``limit``.

    Written without a predicate that XLA could evaluate twice with different
    rounding (``where(p, a / where(p, b, 1), 1)`` gave a / 1 in a fused kernel
    when the two copies of p disagreed at the boundary -- a real bug found by
    the energy-balance test).

    The floor is sqrt(tiny), not tiny: the derivative -limit / size^2 must not
    underflow to 0/0 (soft contacts at the overlap floor have |F| ~ 1e-155 N,
    whose square flushes to zero on CPUs; that made every gradient NaN). No
    physical force is that small, so values are unchanged.
    """
    return jnp.minimum(1.0, limit / jnp.maximum(size, jnp.sqrt(_tiny(size))))


#: largest stretch applied when rotating the history into a new tangent plane
MAX_ROTATION_STRETCH = 10.0


def tangent_part(v: Array, n: Array) -> Array:
    """v - (v.n) n: the part of v in the tangent plane of unit normal n."""
    return v - dot(v, n)[..., None] * n


def rotate_into_plane(x: Array, n: Array) -> Array:
    """A stored tangent vector carried into the current tangent plane: projected, then rescaled to its length.

    The stretch is capped at :data:`MAX_ROTATION_STRETCH` (a vector nearly
    parallel to the new normal is not blown up).

    In float64 the stretch |x| / |x projected| is one square root of the ratio of the squares (a float64 root
    costs ~10 multiplies per pair, docs/performance.md); the floor of the squares is sqrt(tiny), not tiny, so
    that the reverse pass's 1 / floor^2 stays finite, which floors |x| at tiny^(1/4) = 1.2e-77 (units of x).
    In float32 that floor would be 3.3e-10, above the shear histories of mm beads (~1e-11 m), so float32 keeps
    the two norms, each floored at sqrt(tiny) (1.1e-19).
    """
    if x.dtype == jnp.float64:
        floor = jnp.sqrt(_tiny(x))
        length2 = jnp.maximum(dot(x, x), floor)
        x = tangent_part(x, n)
        stretch2 = jnp.minimum(length2 / jnp.maximum(dot(x, x), floor), MAX_ROTATION_STRETCH**2)
        return x * jnp.sqrt(stretch2)[..., None]
    length = _norm(x)
    x = tangent_part(x, n)
    return x * jnp.minimum(length / _norm(x), MAX_ROTATION_STRETCH)[..., None]


#: the tangential conventions (module doc): jaxdem's, and LIGGGHTS' ``tangential history``
CONVENTIONS = ("capped", "liggghts")


def spring_slider(c: Contact, xi: Array, k_t: Array, gamma_t: Array, friction: Array, normal: NormalForce, dt,
                  convention: str = "capped") -> TangentialForce:
    """One step of the elastic-history spring + Coulomb slider (see module doc for the two conventions).

    The same mechanism serves the rolling spring of
    :mod:`jaxdem.contact.rolling` (a torque-like "force", an angle-like history).
    """
    n = c.normal
    v_t = tangent_part(c.velocity, n)
    if convention == "liggghts":
        return _liggghts_slider(c, xi, k_t, gamma_t, friction, normal, dt, v_t)
    # 1. rotate the stored displacement into the current tangent plane (keep its length)
    xi = rotate_into_plane(xi, n)
    # 2. accumulate the relative tangential displacement
    xi = xi + v_t * dt
    # 3. Coulomb slider on the spring; the dashpot acts only while sticking
    limit = friction * jnp.abs(normal.total)
    slip = _shrink(limit, k_t * _norm(xi))
    sliding = slip < 1.0
    xi = xi * slip[..., None]
    f_spring = -k_t[..., None] * xi
    f_damp = jnp.where(sliding[..., None], 0.0, -gamma_t[..., None] * v_t)
    # the dashpot may not push the total past the Coulomb limit either; the
    # history stays the spring part of the force actually applied
    cap = _shrink(limit, _norm(f_spring + f_damp))
    sticking = ~sliding & (cap >= 1.0)
    cap = cap[..., None]
    f_spring, f_damp, xi = f_spring * cap, f_damp * cap, xi * cap
    return _on_contact(c, xi, k_t, f_spring, f_damp, sticking, gamma_t)


def _on_contact(c: Contact, xi: Array, k_t: Array, f_spring: Array, f_damp: Array, sticking: Array, gamma_t: Array) -> TangentialForce:
    """The step's outputs where the contact is active, zero elsewhere (the history is dropped as it opens).

    ``sticking``: where the spring holds (neither the slider nor the cap acted), so that k_t is the contact's
    tangent stiffness and the dashpot gamma_t acts.
    """
    active = c.active[..., None]
    zero = jnp.zeros_like(xi)
    return TangentialForce(
        jnp.where(active, f_spring + f_damp, zero),
        jnp.where(active, xi, zero),
        jnp.where(c.active, 0.5 * k_t * dot(xi, xi), 0.0),
        jnp.where(active, f_spring, zero),
        jnp.where(active, f_damp, zero),
        jnp.where(c.active & sticking, k_t, 0.0),
        jnp.where(c.active & sticking, gamma_t, 0.0),
    )


@pytree_dataclass
class LinearCoulomb:
    """Linear tangential spring with a Coulomb slider (Cundall & Strack 1979).

        F_t = -k_t xi (- gamma_t v_t),  |F_t| <= mu |F_n|,  k_t = ratio * k_n,

    with k_n the normal law's tangent stiffness (the spring constant for a
    linear normal law). With ``damped`` the dashpot is
    gamma_t = 2 zeta sqrt(k_t m*), zeta from the restitution.

    Attributes:
      stiffness_ratio: k_t / k_n, an array leaf (2/7 gives equal normal and
        tangential oscillation periods for a sphere).
      damped: whether the tangential dashpot is present.
      convention: ``"capped"`` (jaxdem's, the default) or ``"liggghts"`` (module doc).
    """

    stiffness_ratio: Array = 2.0 / 7.0
    damped: bool = static_field(default=False)
    convention: str = static_field(default="capped")

    def __post_init__(self):
        _check_convention("LinearCoulomb", self.convention)

    def validate(self) -> None:
        require("LinearCoulomb.stiffness_ratio", self.stiffness_ratio, lambda k: (k > 0) & np.isfinite(k), "finite and > 0")

    def history_width(self, dim: int) -> int:
        return dim

    def stiffness(self, c: Contact, mat: PairMaterial, normal: NormalForce) -> Array:
        return jnp.asarray(self.stiffness_ratio) * normal.stiffness

    def __call__(self, c: Contact, mat: PairMaterial, normal: NormalForce, xi: Array, dt) -> TangentialForce:
        k_t = self.stiffness(c, mat, normal)
        gamma = 2.0 * damping_ratio(mat.restitution) * jnp.sqrt(k_t * c.mass) if self.damped else jnp.zeros_like(k_t)
        return spring_slider(c, xi, k_t, gamma, mat.friction, normal, dt, self.convention)


@pytree_dataclass
class Mindlin:
    """Mindlin no-slip tangential spring with history (LIGGGHTS ``tangential history``).

        k_t = 8 G* sqrt(R* delta),   F_t = -k_t xi - gamma_t v_t,   |F_t| <= mu |F_n|
        gamma_t = 2 sqrt(5/6) |beta| sqrt(k_t m*),  beta = ln e / sqrt(ln^2 e + pi^2)

    Attributes:
      damped: whether the tangential dashpot is present (LIGGGHTS: yes).
      convention: ``"capped"`` (jaxdem's, the default: spring and dashpot capped
        together) or ``"liggghts"`` (LIGGGHTS' step, the dashpot not capped; module doc).
    """

    damped: bool = static_field(default=True)
    convention: str = static_field(default="capped")

    def __post_init__(self):
        _check_convention("Mindlin", self.convention)

    def history_width(self, dim: int) -> int:
        return dim

    def stiffness(self, c: Contact, mat: PairMaterial, normal: NormalForce) -> Array:
        return 8.0 * mat.shear * jnp.sqrt(c.radius * clamped_overlap(c))

    def __call__(self, c: Contact, mat: PairMaterial, normal: NormalForce, xi: Array, dt) -> TangentialForce:
        k_t = self.stiffness(c, mat, normal)
        if self.damped:
            log_e = jnp.log(mat.restitution)
            beta = log_e / jnp.sqrt(log_e**2 + jnp.pi**2)
            gamma = 2.0 * jnp.sqrt(5.0 / 6.0) * jnp.abs(beta) * jnp.sqrt(k_t * c.mass)
        else:
            gamma = jnp.zeros_like(k_t)
        return spring_slider(c, xi, k_t, gamma, mat.friction, normal, dt, self.convention)


def _liggghts_slider(c: Contact, xi: Array, k_t: Array, gamma_t: Array, friction: Array, normal: NormalForce, dt, v_t) -> TangentialForce:
    """LIGGGHTS-PUBLIC 3.8's ``tangential history`` (src/tangential_model_history.h), step for step.

    xi += v_t dt, then projected into the tangent plane (not rescaled); if
    k_t |xi| > mu |F_n| the spring force is scaled to the limit, xi = -F_t / k_t,
    and no dashpot acts; else F_t = -k_t xi - gamma_t v_t, not capped.
    """
    n = c.normal
    xi = tangent_part(xi + v_t * dt, n)
    slip = _shrink(friction * jnp.abs(normal.total), k_t * _norm(xi))
    xi = xi * slip[..., None]
    f_spring = -k_t[..., None] * xi
    f_damp = jnp.where((slip < 1.0)[..., None], 0.0, -gamma_t[..., None] * v_t)
    return _on_contact(c, xi, k_t, f_spring, f_damp, slip >= 1.0, gamma_t)


def _check_convention(owner: str, convention: str) -> None:
    if convention not in CONVENTIONS:
        raise ValueError(f"{owner}.convention must be one of {CONVENTIONS}; got {convention!r}")


def _virgin(size: Array, limit: Array, slip_size: Array) -> Array:
    """Mindlin-Deresiewicz virgin curve |F| = mu N [1 - (1 - r)^{3/2}], r = s/s* (capped at full slip r >= 1).

    Written without cancellation: with q = sqrt(1 - r), 1 - q^3 = (1 - q)(1 + q + q^2) and 1 - q = r / (1 + q), so

        1 - (1 - r)^{3/2} = r [1 + (1 - r) / (1 + q)],

    a sum of positive terms, exact to a few ulps for every r in [0, 1] (the direct form loses ~eps / r: at
    r = 1e-12 its force was 1e-4 off the Mindlin slope 8 G* a s). The root's argument is floored at tiny so that
    the reverse pass at r = 1 (gross slip) multiplies a finite 1 / (2 sqrt(tiny)) by (1 - r) = 0.
    """
    ratio = jnp.minimum(size / jnp.maximum(slip_size, _tiny(slip_size)), 1.0)
    rest = 1.0 - ratio
    return limit * ratio * (1.0 + rest / (1.0 + jnp.sqrt(jnp.maximum(rest, _tiny(rest)))))


@pytree_dataclass
class MindlinDeresiewicz:
    """Mindlin & Deresiewicz (1953) tangential law: microslip with load/unload/reload memory.

    For two elastic spheres pressed by a constant normal force N, a
    tangential displacement s (of i relative to j) loads the contact along
    the *virgin curve* (Johnson 1985, §7.4 eqs. 7.56-7.59):

        |F| = f(s) = mu N [1 - (1 - s/s*)^{3/2}],   s* = 3 mu N / (16 G* a),  a = sqrt(R* delta),

    whose initial slope is the no-slip Mindlin stiffness 8 G* a and which
    reaches mu N (gross sliding) at s = s*. On reversal at a turning point
    (s_r, F_r) the contact unloads (and later reloads) along

        F = F_r - 2 f(|s - s_r| / 2) (s - s_r)/|s - s_r|,

    which is Mindlin & Deresiewicz's unloading/reloading curve (Masing's rule:
    the virgin curve scaled by two about the turning point). A symmetric
    cycle between +-s_a therefore traces the closed-form hysteresis loop,
    and the energy lost per cycle is the loop's area (frictional microslip;
    there is no dashpot).

    Implementation (incremental, as in Thornton & Yin 1991 / Vu-Quoc & Zhang
    1999, but written in the displacement form of the curves above): each
    step the stored vectors are carried into the current tangent plane, the
    tangential increment v_t dt is added, and a turning point is recorded
    when the increment points against the current loading direction. The
    memory is the latest turning point only: an inner unload-reload loop
    does not return to the outer branch (the "wiping out" rule is not
    modelled), and when N varies s* follows N with the force kept within
    mu N (Coulomb), which approximates Thornton's (1991) variable-N rules.

    History (3 dim + 1 entries): s (dim), s_r (dim), F_r (dim), and a flag
    (1 after the first reversal).

    Energy: the law returns no stored elastic energy (the hysteretic spring
    has none in closed form); ``System(track_energy=True)`` refuses it.

    Stable step: the runner's alarm takes the no-slip slope 8 G* a (the slope
    at the start of every branch) where the contact is not in gross slip: a
    mode that grows at the step's Nyquist frequency reverses every step and so
    sees that slope, not the softer secant or tangent of the current branch.

    References:
      R. D. Mindlin, H. Deresiewicz (1953) J. Appl. Mech. 20:327-344.
      K. L. Johnson (1985) Contact Mechanics, CUP, §7.4.
      C. Thornton, K. K. Yin (1991) Powder Technol. 65:153-166.
      L. Vu-Quoc, X. Zhang (1999) Proc. R. Soc. Lond. A 455:4013-4044.
      O'Sullivan (2011) §3.7.1.
    """

    def history_width(self, dim: int) -> int:
        return 3 * dim + 1

    def stiffness(self, c: Contact, mat: PairMaterial, normal: NormalForce) -> Array:
        """Initial (no-slip) stiffness 8 G* sqrt(R* delta)."""
        return 8.0 * mat.shear * jnp.sqrt(c.radius * clamped_overlap(c))

    def __call__(self, c: Contact, mat: PairMaterial, normal: NormalForce, history: Array, dt) -> TangentialForce:
        n = c.normal
        dim = n.shape[-1]
        s, s_r, f_r = (rotate_into_plane(history[..., k * dim:(k + 1) * dim], n) for k in range(3))
        turned = history[..., 3 * dim] > 0.5
        limit = mat.friction * jnp.abs(normal.total)
        k0 = self.stiffness(c, mat, normal)
        slip = 1.5 * limit / k0  # s* = 3 mu N / (16 G* a)

        def force(s, s_r, f_r, turned):
            """The force on the current branch, capped at mu N, and the cap's factor (1 where it did not act)."""
            d = jnp.where(turned[..., None], s - s_r, s)
            size = _norm(d)
            branch = f_r - (2.0 * _virgin(0.5 * size, limit, slip) / size)[..., None] * d
            virgin = -(_virgin(size, limit, slip) / size)[..., None] * d
            f = jnp.where(turned[..., None], branch, virgin)
            cap = _shrink(limit, _norm(f))
            return f * cap[..., None], cap

        step = tangent_part(c.velocity, n) * dt
        # a turning point where the increment opposes the current loading direction
        loading = jnp.where(turned[..., None], s - s_r, s)
        reverse = dot(step, loading) < 0
        f_now, _ = force(s, s_r, f_r, turned)
        s_r = jnp.where(reverse[..., None], s, s_r)
        f_r = jnp.where(reverse[..., None], f_now, f_r)
        turned = turned | reverse
        s = s + step
        # gross sliding: the displacement from the origin (turning point) is held at s* (2 s*)
        d = jnp.where(turned[..., None], s - s_r, s)
        reach = jnp.where(turned, 2.0 * slip, slip)
        held = _shrink(reach, _norm(d))
        d = d * held[..., None]
        s = jnp.where(turned[..., None], s_r + d, d)
        f, cap = force(s, s_r, f_r, turned)
        active = c.active[..., None]
        zero = jnp.zeros_like(f)
        out = jnp.concatenate([s, s_r, f_r, turned[..., None].astype(s.dtype)], axis=-1)
        f = jnp.where(active, f, zero)
        # the stable-step alarm's stiffness: a reversal starts a branch of slope f'(0) = 8 G* a (Masing), and an
        # unstable mode reverses every step, so the no-slip slope is the contact's stiffest response wherever it is
        # not in gross slip (neither the displacement held at the reach nor the Coulomb cap acted)
        sticking = c.active & (held >= 1.0) & (cap >= 1.0)
        stiffness = jnp.where(sticking, k0, 0.0)
        return TangentialForce(f, jnp.where(active, out, 0.0), jnp.zeros_like(limit), f, zero, stiffness, jnp.zeros_like(limit))
