"""Mindlin-Deresiewicz tangential law: the hysteresis loop under cyclic tangential displacement at constant N.

Closed form (Johnson 1985, §7.4): loading T = mu N [1 - (1 - s/s*)^{3/2}], s* = 3 mu N / (16 G* a);
unloading from (s_a, T_a): T = T_a - 2 mu N [1 - (1 - (s_a - s)/(2 s*))^{3/2}]; reloading symmetric.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_grad_matches_fd, assert_pairs_opposite, spinning_cluster

import jaxdem as jd
from jaxdem import forces
from jaxdem.contact import Contact
from jaxdem.materials import PairMaterial

E_STAR, G_STAR, MU, R_STAR, DELTA = 2.0e9, 8.0e8, 0.4, 5e-3, 2e-6
N = 4.0 / 3.0 * E_STAR * np.sqrt(R_STAR) * DELTA**1.5
A = np.sqrt(R_STAR * DELTA)
S_STAR = 3 * MU * N / (16 * G_STAR * A)
MAT = PairMaterial(jnp.asarray(E_STAR), jnp.asarray(G_STAR), jnp.asarray(MU), jnp.asarray(1.0))


def closed_form_loop(path):
    """T(s) along a path 0 -> +s_a -> -s_a -> +s_a ... (turning points where the path reverses)."""
    f = lambda x: MU * N * (1 - (1 - np.minimum(x / S_STAR, 1.0)) ** 1.5)
    out, turn_s, turn_t, sign = [], None, None, 1.0
    for k, s in enumerate(path):
        if k > 0 and turn_s is None and s < path[k - 1]:
            turn_s, turn_t, sign = path[k - 1], out[-1], -1.0
        elif k > 1 and turn_s is not None and np.sign(s - path[k - 1]) != sign:
            turn_s, turn_t, sign = path[k - 1], out[-1], -sign
        if turn_s is None:
            out.append(f(s))
        else:
            out.append(turn_t + sign * 2 * f(abs(s - turn_s) / 2))
    return np.array(out)


def triangle(amplitude, cycles=1.25, per_quarter=1500):
    quarter = np.linspace(0, amplitude, per_quarter + 1)[1:]
    legs = [quarter, amplitude - 2 * np.linspace(0, amplitude, 2 * per_quarter + 1)[1:], -amplitude + 2 * np.linspace(0, amplitude, 2 * per_quarter + 1)[1:]]
    path = np.concatenate([legs[0]] + [legs[1], legs[2]] * int(cycles) + ([legs[1][: per_quarter]] if cycles % 1 else []))
    return np.concatenate([[0.0], path])


MODEL = jd.ContactModel(jd.Hertz(), jd.MindlinDeresiewicz())


def _drive(path, direction, model=MODEL):
    """Evaluate the model along a prescribed tangential displacement path (constant overlap)."""
    dim = len(direction)
    n = np.zeros(dim)
    n[-1] = 1.0
    direction = jnp.asarray(direction) / np.linalg.norm(direction)
    dt = 1.0
    steps = jnp.diff(jnp.asarray(path))

    def one(h, ds):
        c = Contact(jnp.asarray(n), jnp.asarray(DELTA), ds / dt * direction, jnp.asarray(2 * R_STAR), jnp.asarray(R_STAR),
                    jnp.asarray(1e-3), jnp.asarray(True))
        out = model(c, MAT, h, dt)
        return out.history, (jnp.sum(out.force * direction), out.normal_force)

    h0 = jnp.zeros(model.history_width(dim))
    return jax.jit(lambda s: jax.lax.scan(one, h0, s))(steps)[1]


@pytest.mark.parametrize("amplitude", [0.6, 1.5])
@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (1.0, -2.0, 0.0), (1.0, 0.0)])
def test_hysteresis_loop_matches_closed_form(amplitude, direction):
    path = triangle(amplitude * S_STAR)
    ft, fn = _drive(path, direction)
    np.testing.assert_allclose(np.asarray(fn), N, rtol=1e-12)
    expected = closed_form_loop(path[1:])
    # the force on i opposes its displacement; one increment of lag at the turning points
    np.testing.assert_allclose(-np.asarray(ft), expected, atol=2e-3 * MU * N)
    assert np.abs(np.asarray(ft)).max() <= MU * N * (1 + 1e-12)
    if amplitude > 1:
        assert np.abs(np.asarray(ft)).max() == pytest.approx(MU * N, rel=1e-9)  # gross sliding


def test_initial_stiffness_is_mindlin_and_loop_dissipates():
    path = triangle(0.6 * S_STAR, cycles=1.0)
    ft = -np.asarray(_drive(path, (1.0, 0.0, 0.0))[0])
    k0 = (ft[1] - ft[0]) / (path[2] - path[1])
    assert k0 == pytest.approx(8 * G_STAR * A, rel=1e-3)
    # area of the closed loop (second and third legs) is the energy dissipated by microslip, > 0
    loop = slice(len(path) // 5, None)
    area = np.trapezoid(ft[loop], path[1:][loop])
    assert area > 0
    assert area == pytest.approx(np.trapezoid(closed_form_loop(path[1:])[loop], path[1:][loop]), rel=5e-3)


def test_md_in_a_cluster_obeys_newtons_third_law():
    system, _, sim = spinning_cluster(jd.ContactModel(jd.Hertz(), jd.MindlinDeresiewicz()), 3, key=1)
    assert sim.history.shape[-1] == 10
    pc = forces.particle_contacts(system, sim.state, sim.neighbours.idx, sim.history, 0.0)
    assert_pairs_opposite(pc.force, sim.neighbours.idx)


def test_gradient_wrt_friction_matches_finite_differences():
    path = triangle(0.8 * S_STAR, cycles=1.0, per_quarter=200)

    def area(mu):
        mat = MAT._replace(friction=mu)
        model = MODEL
        n = jnp.array([0.0, 0.0, 1.0])

        def one(h, ds):
            c = Contact(n, jnp.asarray(DELTA), ds * jnp.array([1.0, 0, 0]), jnp.asarray(2 * R_STAR), jnp.asarray(R_STAR), jnp.asarray(1e-3), jnp.asarray(True))
            out = model(c, mat, h, 1.0)
            return out.history, out.force[0] * ds

        return jnp.sum(jax.lax.scan(one, jnp.zeros(10), jnp.diff(jnp.asarray(path)))[1])

    assert_grad_matches_fd(area, MU)


@pytest.mark.parametrize("ratio", [1e-14, 1e-10, 1e-6, 1e-3, 0.3, 0.9, 1.0 - 1e-9, 1.0, 2.0])
def test_virgin_curve_has_no_cancellation(ratio):
    """|F| = mu N [1 - (1 - r)^{3/2}] to a few ulps at every r = s/s*, against the same curve in 50-digit
    arithmetic (the direct form lost ~eps / r: 1e-4 relative at r = 1e-12, so a tiny shear history was
    pushed by the wrong force); its gradient is finite at r = 1 and past it (gross slip)."""
    from decimal import Decimal, localcontext

    from jaxdem.contact.tangential import _virgin

    with localcontext() as ctx:
        ctx.prec = 50
        r = min(Decimal(ratio), Decimal(1))
        expected = float(Decimal(MU * N) * (1 - (1 - r) * (1 - r).sqrt()))
    got = float(_virgin(jnp.asarray(ratio * S_STAR), jnp.asarray(MU * N), jnp.asarray(S_STAR)))
    assert got == pytest.approx(expected, rel=4 * np.finfo(float).eps, abs=0.0)
    grad = jax.grad(lambda s: _virgin(s, jnp.asarray(MU * N), jnp.asarray(S_STAR)))(jnp.asarray(ratio * S_STAR))
    assert np.isfinite(float(grad))
    if ratio < 1e-6:  # the slope is the Mindlin stiffness 1.5 mu N / s* = 8 G* a
        assert float(grad) == pytest.approx(8 * G_STAR * A, rel=1e-6, abs=0.0)
