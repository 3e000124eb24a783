"""Parameter transforms, the curve loss, the Gauss-Newton covariance (closed form on a linear model), the
fitting loops and CMA-ES on a toy model."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxdem.calibrate import (
    Curve,
    Parameter,
    ParameterSpace,
    calibrate,
    cma_es,
    curve_loss,
    residuals,
)


@pytest.mark.parametrize("p", [Parameter("a", 0.3), Parameter("a", 2e9, log=True), Parameter("a", 0.3, 0.0, 1.0),
                               Parameter("a", 5e8, 1e8, 1e10, log=True)])
def test_transforms_round_trip_and_respect_bounds(p):
    u = p.to_unconstrained(p.initial)
    np.testing.assert_allclose(float(p.to_physical(jnp.asarray(u))), p.initial, rtol=1e-12)
    if p.lower is not None:
        for v in (-50.0, 0.0, 50.0):
            assert p.lower <= float(p.to_physical(jnp.asarray(v))) <= p.upper
    if p.log:
        assert float(p.to_physical(jnp.asarray(-30.0))) > 0


def test_parameter_validation_names_the_parameter():
    with pytest.raises(ValueError, match="'E'.*log=True"):
        Parameter("E", -1.0, log=True)
    with pytest.raises(ValueError, match="'mu'.*inside"):
        Parameter("mu", 2.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="'mu'.*both"):
        Parameter("mu", 0.5, lower=0.0)
    with pytest.raises(ValueError, match="unique"):
        ParameterSpace([Parameter("a", 1.0), Parameter("a", 2.0)])
    with pytest.raises(ValueError, match="'c'.*equal"):
        Curve("c", [0, 1], [1, 2, 3])


def test_curve_loss_interpolates_on_the_measured_axis():
    """Two curves on their own x-axes; the model's curve is linear, so interpolation is exact."""
    x_model = jnp.linspace(0, 1, 11)
    pred = {"a": (x_model, 2 * x_model), "b": (x_model, 1 + x_model)}
    ca = Curve("a", [0.15, 0.55, 0.95], [0.3, 1.1, 1.9])  # exactly on the model
    cb = Curve("b", [0.25, 0.75], [1.25 + 0.1, 1.75], weight=2.0, scale=0.5)
    r = np.asarray(residuals([ca, cb], pred))
    np.testing.assert_allclose(r[:3], 0.0, atol=1e-14)
    np.testing.assert_allclose(r[3:], [np.sqrt(2.0 / 2) * -0.1 / 0.5, 0.0], atol=1e-14)
    np.testing.assert_allclose(float(curve_loss([ca, cb], pred)), (0.1 / 0.5) ** 2, rtol=1e-12)
    with pytest.raises(KeyError, match="'c'"):
        residuals([Curve("c", [0.1], [1.0])], pred)


def _linear_data(seed=0, n=40, noise=0.05):
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 2.0, n)
    y = 1.5 * x + 0.7 + noise * rng.normal(size=n)
    return x, y


def _line(theta):
    xm = jnp.linspace(-1.0, 3.0, 401)  # fine enough that interpolation of a line is exact
    return {"y": (xm, theta["a"] * xm + theta["b"])}


@pytest.mark.parametrize("method", ["gauss-newton", "optax"])
def test_linear_model_fit_and_covariance_match_closed_form(method):
    """y = a x + b: least squares and its covariance s^2 (X^T X)^-1, s^2 = RSS/(n-2), in closed form."""
    x, y = _linear_data()
    curve = Curve("y", x, y, scale=1.0)
    space = ParameterSpace([Parameter("a", 0.5), Parameter("b", 0.0)])
    if method == "optax":
        res = calibrate(_line, space, [curve], optimizer=optax.adam(0.05), iterations=1500)
    else:
        res = calibrate(_line, space, [curve], method="gauss-newton", iterations=20)
    design = np.stack([x, np.ones_like(x)], axis=1)
    coef, rss = np.linalg.lstsq(design, y, rcond=None)[:2]
    cov = rss[0] / (len(x) - 2) * np.linalg.inv(design.T @ design)
    np.testing.assert_allclose([res.params["a"], res.params["b"]], coef, rtol=1e-6 if method == "gauss-newton" else 1e-4)
    np.testing.assert_allclose(res.covariance, cov, rtol=1e-5 if method == "gauss-newton" else 1e-3)
    np.testing.assert_allclose(res.loss, rss[0] / len(x), rtol=1e-6 if method == "gauss-newton" else 1e-4)
    assert res.loss_history[0] > res.loss_history[-1]
    assert res.evaluations["jacobian"] >= 1


def test_log_parameter_covariance_is_carried_by_the_transform():
    """y = exp(u) x fitted with a log parameter: std(theta) = theta * std(u) (delta method), = the linear result."""
    x, y = _linear_data(1)
    y = y - 0.7
    curve = Curve("y", x, y, scale=1.0)
    res = calibrate(lambda t: {"y": (jnp.linspace(-1, 3, 401), t["a"] * jnp.linspace(-1, 3, 401))},
                    ParameterSpace([Parameter("a", 1.0, log=True)]), [curve], method="gauss-newton", iterations=30)
    a = x @ y / (x @ x)
    var = np.sum((y - a * x) ** 2) / (len(x) - 1) / (x @ x)
    np.testing.assert_allclose(res.params["a"], a, rtol=1e-8)
    np.testing.assert_allclose(res.std["a"], np.sqrt(var), rtol=1e-6)


def test_cma_es_reaches_the_least_squares_fit_and_counts_simulations():
    x, y = _linear_data()
    curve = Curve("y", x, y, scale=1.0)
    space = ParameterSpace([Parameter("a", 0.5), Parameter("b", 0.0)])
    coef = np.linalg.lstsq(np.stack([x, np.ones_like(x)], axis=1), y, rcond=None)[0]
    res = cma_es(_line, space, [curve], sigma0=0.5, max_evaluations=2000, population=8)
    np.testing.assert_allclose([res.params["a"], res.params["b"]], coef, rtol=1e-3)
    assert res.evaluations["forward"] > 8 and res.evaluations["gradient"] == 0
    assert np.all(np.diff(res.loss_history) <= 0)


def test_result_plot(tmp_path):
    x, y = _linear_data()
    res = calibrate(_line, ParameterSpace([Parameter("a", 0.5), Parameter("b", 0.0)]), [Curve("y", x, y)],
                    method="gauss-newton", iterations=5)
    fig = res.plot(path=tmp_path / "fit.png")
    assert (tmp_path / "fit.png").stat().st_size > 1000
    assert len(fig.axes) == 1


def test_trial_jacobian_gives_the_same_fit_for_fewer_passes():
    x = np.linspace(0.0, 1.0, 20)
    curve = Curve("y", x, 2.0 * np.exp(-1.5 * x))
    space = ParameterSpace([Parameter("a", 1.0, log=True), Parameter("b", 0.5, log=True)])

    def model(theta):
        xs = jnp.asarray(x)
        return {"y": (xs, theta["a"] * jnp.exp(-theta["b"] * xs))}

    fast = calibrate(model, space, [curve], method="gauss-newton", iterations=30, jacobian_at_trial=True)
    slow = calibrate(model, space, [curve], method="gauss-newton", iterations=30, jacobian_at_trial=False)
    np.testing.assert_allclose([fast.params["a"], fast.params["b"]], [2.0, 1.5], rtol=1e-6)
    np.testing.assert_allclose(fast.loss_history, slow.loss_history, rtol=1e-10, atol=1e-30)  # the same iterates
    f, s = fast.evaluations, slow.evaluations
    assert f["forward"] + f["jacobian"] < s["forward"] + s["jacobian"]


def test_broyden_secant_fit_reaches_the_optimum_with_fewer_jacobians():
    """The secant Levenberg-Marquardt finds the same optimum and covariance as the exact one, with fewer Jacobians."""
    x = np.linspace(0.0, 1.0, 20)
    curve = Curve("y", x, 2.0 * np.exp(-1.5 * x) + 0.01 * np.sin(17 * x))  # a small misfit: a non-zero residual
    space = ParameterSpace([Parameter("a", 0.7, log=True), Parameter("b", 0.3, log=True)])

    def model(theta):
        xs = jnp.asarray(x)
        return {"y": (xs, theta["a"] * jnp.exp(-theta["b"] * xs))}

    exact = calibrate(model, space, [curve], method="gauss-newton", iterations=60, jacobian_update="exact")
    secant = calibrate(model, space, [curve], method="gauss-newton", iterations=60, jacobian_update="broyden")
    np.testing.assert_allclose([secant.params["a"], secant.params["b"]], [exact.params["a"], exact.params["b"]], rtol=1e-6)
    np.testing.assert_allclose(secant.loss, exact.loss, rtol=1e-8)
    np.testing.assert_allclose(secant.covariance, exact.covariance, rtol=1e-5)  # from an exact J at the optimum
    assert secant.evaluations["jacobian"] < exact.evaluations["jacobian"]
    assert np.all(np.diff(secant.loss_history) < 0)
    with pytest.raises(ValueError, match="jacobian_update"):
        calibrate(model, space, [curve], method="gauss-newton", jacobian_update="bfgs")


def test_a_secant_fit_compiles_its_jacobian_program_once():
    """The covariance at a secant fit's optimum needs an exact Jacobian: the fit's own compiled Jacobian program
    gives it (a fresh ``jacfwd`` wrapper would compile it again: on a lab rollout, the costliest compilation)."""
    import jax.monitoring as monitoring

    from jaxdem.calibrate import fit as fit_module

    x = np.linspace(0.0, 1.0, 20)
    curve = Curve("y", x, 2.0 * np.exp(-1.5 * x) + 0.01 * np.sin(17 * x))
    space = ParameterSpace([Parameter("a", 0.7, log=True), Parameter("b", 0.3, log=True)])

    def model(theta):
        xs = jnp.asarray(x)
        return {"y": (xs, theta["a"] * jnp.exp(-theta["b"] * xs))}

    wrappers, compiled, listening = [], [], [True]
    original = fit_module.jacobian_and_residual
    monitoring.register_event_duration_secs_listener(
        lambda event, duration, **kw: compiled.append(1) if listening and event == "/jax/core/compile/backend_compile_duration" else None)
    try:
        fit_module.jacobian_and_residual = lambda fn: wrappers.append(fn) or original(fn)
        # stopped after accepted secant steps: its last J is an update, so the optimum needs an exact one
        result = calibrate(model, space, [curve], method="gauss-newton", iterations=3, jacobian_update="broyden")
        n_fit = len(compiled)
        again = jax.jit(original(fit_module.objective(model, space, [curve])[0]))(jnp.asarray(space.initial()))
    finally:
        fit_module.jacobian_and_residual = original
    assert len(wrappers) == 1, "one Jacobian program per fit, the final (exact) Jacobian included"
    assert result.evaluations["jacobian"] >= 2 and result.evaluations["forward"] == 3  # exact Js at the start and the end
    assert len(compiled) > n_fit and again[0].shape == (20, 2)  # (a fresh wrapper does compile: the count sees it)
    listening.clear()  # the listener cannot be removed: it stops counting


def test_written_out_dot_has_the_reduction_tangent():
    from jaxdem.contact.geometry import dot

    a, b = jnp.asarray(np.random.default_rng(0).normal(size=(5, 3))), jnp.asarray(np.random.default_rng(1).normal(size=(5, 3)))
    ta, tb = a[::-1], b[::-1]
    np.testing.assert_allclose(dot(a, b), jnp.sum(a * b, axis=-1), rtol=1e-14)
    got = jax.jvp(dot, (a, b), (ta, tb))[1]
    np.testing.assert_allclose(got, jnp.sum(ta * b + a * tb, axis=-1), rtol=1e-14)
    g = jax.grad(lambda a: jnp.sum(dot(a, b) ** 2))(a)
    np.testing.assert_allclose(g, 2 * jnp.sum(a * b, axis=-1)[:, None] * b, rtol=1e-13)
