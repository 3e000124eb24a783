"""Bad input to the lab scenes, the servo stages and the calibration gets an error naming the argument the
user passed and what is allowed (not a NaN, a hang, a silently ignored value or an internal field's name).

Almost every check raises before anything compiles (the scenes validate before they touch ``system`` or
``lab``, so ``None`` stands in for both); one tiny periodic gas is built for the default confining stress.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.calibrate import Curve, Parameter, ParameterSpace, calibrate, cma_es
from jaxdem.lab import Stage, scenes

NAN, INF = float("nan"), float("inf")


# ---- 1. misspelt material keys -------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [scenes.periodic_specimen, scenes.box_specimen])
def test_specimen_refuses_unknown_material_keys_and_lists_the_allowed_ones(make):
    with pytest.raises(ValueError, match=r"unknown material parameter\(s\) 'E'; allowed: radius, width, young, poisson"):
        make(n=12, dim=2, E=5e7)
    with pytest.raises(ValueError, match="'frict', 'yuong'"):
        make(n=12, dim=2, yuong=1e8, frict=0.3)
    with pytest.raises(ValueError, match="dim must be 2 or 3; got 4"):
        make(n=12, dim=4)
    with pytest.raises(ValueError, match="n must be a positive integer; got 0"):
        make(n=0, dim=2)


# ---- 2. element tests: signs, rates, confining stress, record_every --------------------------------------------

AXIAL_TESTS = [scenes.drained_triaxial, scenes.constant_volume, scenes.oedometric]


@pytest.mark.parametrize("test", AXIAL_TESTS + [scenes.simple_shear])
@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("bad", [-0.1, 0.0, NAN, INF])
def test_tests_refuse_non_positive_or_non_finite_strains_and_rates(test, which, bad):
    """No abs(): a negative strain (a tension-positive habit) is refused, not run as compression; zero is not a
    one-record run; NaN is not 'cannot convert float NaN to integer'; the message names the argument."""
    names = ("shear_rate", "shear_strain") if test is scenes.simple_shear else ("axial_rate", "axial_strain")
    args = [4.0, 0.1]
    args[which] = bad
    with pytest.raises(ValueError, match=rf"^{names[which]} must be finite and > 0 .*'Signs'"):
        test(None, None, *args)


@pytest.mark.parametrize("test", AXIAL_TESTS + [scenes.simple_shear])
def test_tests_refuse_bad_record_every_by_name(test):
    for bad in (0, -500, 2.5, "500"):
        with pytest.raises(ValueError, match="record_every must be a positive integer"):
            test(None, None, 4.0, 0.1, record_every=bad)


def test_confining_normal_stress_and_max_rate_are_named():
    with pytest.raises(ValueError, match=r"^confining must be finite and > 0 Pa"):
        scenes.drained_triaxial(None, None, 4.0, 0.1, confining=-100)
    with pytest.raises(ValueError, match=r"^confining must be"):
        scenes.drained_triaxial(None, None, 4.0, 0.1, confining=NAN)
    with pytest.raises(ValueError, match=r"^normal_stress must be finite and > 0 Pa"):
        scenes.simple_shear(None, None, 4.0, 0.1, normal_stress=0.0)
    for bad in (0.0, -1.0, NAN):
        with pytest.raises(ValueError, match=r"^max_rate must be finite and > 0 1/s"):
            scenes.drained_triaxial(None, None, 4.0, 0.1, max_rate=bad)
        with pytest.raises(ValueError, match=r"^max_rate must be"):
            scenes.simple_shear(None, None, 4.0, 0.1, max_rate=bad)
    with pytest.raises(ValueError, match=r"^axial_rate must be a real number; got '4'"):
        scenes.oedometric(None, None, "4", 0.1)


@pytest.fixture(scope="module")
def gas():
    return scenes.periodic_specimen(n=12, dim=2, seed=0, young=1e8)


def test_default_confining_of_an_unloaded_gas_is_refused_naming_the_argument(gas):
    """The default (the current mean stress) of a gas without contacts is 0 Pa: say so, not 'Stage.stress'."""
    system, lab = gas
    with pytest.raises(ValueError, match=r"^confining: the default, the specimen's current mean stress, is 0\.0 Pa"):
        scenes.drained_triaxial(system, lab, 4.0, 0.1)
    with pytest.raises(ValueError, match=r"^normal_stress: the default"):
        scenes.simple_shear(system, lab, 4.0, 0.1)


# ---- 3. consolidate ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, message", [
    ({"friction": -0.5}, r"^friction must be finite and >= 0"),
    ({"friction": NAN}, r"^friction must be finite and >= 0"),
    ({"max_steps": 100, "record_every": 500}, r"^max_steps \(100\) must be >= record_every \(500\)"),
    ({"record_every": 0}, r"^record_every must be a positive integer"),
    ({"max_steps": 0}, r"^max_steps must be a positive integer"),
    ({"tolerance": 0.0}, r"^tolerance must be finite and > 0"),
    ({"tolerance": -0.01}, r"^tolerance must be finite and > 0"),
    ({"tolerance": NAN}, r"^tolerance must be finite and > 0"),
    ({"max_rate": 0.0}, r"^max_rate must be finite and > 0 1/s"),
])
def test_consolidate_refuses_bad_options_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        scenes.consolidate(None, None, 1e5, **kwargs)


@pytest.mark.parametrize("pressure", [-1e5, 0.0, NAN, INF])
def test_consolidate_names_the_pressure(pressure):
    with pytest.raises(ValueError, match=r"^pressure must be finite and > 0 Pa"):
        scenes.consolidate(None, None, pressure)


# ---- 4. Stage.create --------------------------------------------------------------------------------------------

def test_stage_refuses_non_finite_strain_rates_and_stresses():
    with pytest.raises(ValueError, match=r"Stage\.strain_rate must be finite.*got .*nan.* at index \[0, 0\]"):
        Stage.create([False, False], strain_rate=[NAN, -1.0])
    with pytest.raises(ValueError, match=r"Stage\.strain_rate must be finite.*got .*inf.* at index \[0, 1\]"):
        Stage.create([False, False], strain_rate=[[0.0, INF], [0.0, -1.0]])
    with pytest.raises(ValueError, match=r"Stage\.stress must be finite"):
        Stage.create([True, False], strain_rate=[0.0, -1.0], stress=[1e5, NAN])  # even on an ignored axis
    with pytest.raises(ValueError, match=r"Stage\.stress must be finite"):
        Stage.create([True, True], stress=INF)
    stage = Stage.create([True, False], strain_rate=[0.0, -1.0], stress=1e5)  # valid input unchanged
    np.testing.assert_array_equal(np.asarray(stage.strain_rate), [[0.0, 0.0], [0.0, -1.0]])


# ---- 5. calibration ---------------------------------------------------------------------------------------------

X = np.linspace(0.0, 1.0, 8)


def _line(theta):
    xs = jnp.asarray(X)
    return {"y": (xs, theta["a"] * xs)}


def _curve(**kw):
    return Curve("y", X, 2.0 * X, **kw)


SPACE = ParameterSpace([Parameter("a", 1.0)])


@pytest.mark.parametrize("method", ["optax", "gauss-newton"])
def test_a_decreasing_model_x_is_refused_naming_the_curve(method):
    def backwards(theta):
        xs = jnp.asarray(X[::-1])
        return {"y": (xs, theta["a"] * xs)}

    with pytest.raises(ValueError, match=r"curve 'y': x must be non-decreasing.*x\[0\] = 1\.0 > x\[1\]"):
        calibrate(backwards, SPACE, [_curve()], method=method, iterations=2)


def test_cma_es_checks_the_model_output_too():
    def backwards(theta):
        xs = jnp.asarray(X[::-1])
        return {"y": (xs, theta["a"] * xs)}

    with pytest.raises(ValueError, match=r"curve 'y': x must be non-decreasing"):
        cma_es(backwards, SPACE, [_curve()], max_evaluations=10)
    with pytest.raises(ValueError, match="curves must hold at least one Curve"):
        cma_es(_line, SPACE, [], max_evaluations=10)


def test_repeated_model_x_is_accepted_and_a_valid_fit_is_unchanged():
    def plateau(theta):  # a held strain (two equal x) is not a decrease
        xs = jnp.asarray(np.concatenate([[0.0], X]))
        return {"y": (xs, theta["a"] * xs)}

    res = calibrate(plateau, SPACE, [_curve()], method="gauss-newton", iterations=5)
    assert res.params["a"] == pytest.approx(2.0, rel=1e-8)


@pytest.mark.parametrize("lower, upper", [(-np.inf, np.inf), (0.0, np.inf), (NAN, 2.0)])
def test_parameter_bounds_must_be_finite(lower, upper):
    with pytest.raises(ValueError, match=r"Parameter 'E': (lower|upper) must be finite"):
        Parameter("E", 1.0, lower, upper)


def test_parameter_initial_must_be_a_real_number():
    with pytest.raises(ValueError, match=r"Parameter 'E': initial must be a real number; got '1.0'"):
        Parameter("E", "1.0")
    with pytest.raises(ValueError, match=r"Parameter 'E': lower must be a real number"):
        Parameter("E", 1.0, "0", 2.0)


@pytest.mark.parametrize("bad", [0.0, -1.0, NAN])
def test_max_step_must_be_positive(bad):
    with pytest.raises(ValueError, match=r"^max_step must be > 0"):
        calibrate(_line, SPACE, [_curve()], method="gauss-newton", max_step=bad)


def test_other_calibrate_options_are_checked_by_name():
    with pytest.raises(ValueError, match=r"^curves must hold at least one Curve"):
        calibrate(_line, SPACE, [])
    with pytest.raises(TypeError, match=r"^curves\[0\] must be a Curve"):
        calibrate(_line, SPACE, [(X, 2 * X)])
    for bad in (2.5, 0, "3"):
        with pytest.raises(ValueError, match=r"^iterations must be a positive integer"):
            calibrate(_line, SPACE, [_curve()], iterations=bad)
    with pytest.raises(ValueError, match=r"^tolerance must be finite and >= 0"):
        calibrate(_line, SPACE, [_curve()], tolerance=NAN)
    with pytest.raises(ValueError, match=r"^damping must be finite and > 0"):
        calibrate(_line, SPACE, [_curve()], method="gauss-newton", damping=0.0)


def test_a_model_returning_nan_is_named_with_the_parameters():
    def broken(theta):
        xs = jnp.asarray(X)
        return {"y": (xs, jnp.log(theta["a"] - 2.0) * xs)}  # NaN at a = 1

    for method in ("optax", "gauss-newton"):
        with pytest.raises(ValueError, match=r"non-finite values: curve 'y', y\[0\] = nan, at the parameters \{'a': 1\.0\}"):
            calibrate(broken, SPACE, [_curve()], method=method, iterations=2)


def test_a_non_finite_jacobian_is_named_not_an_svd_failure():
    def kinked(theta):  # finite values, infinite slope at a = 0
        xs = jnp.asarray(X)
        return {"y": (xs, jnp.sqrt(jnp.abs(theta["a"])) * xs)}

    space = ParameterSpace([Parameter("a", 0.0)])
    with pytest.raises(ValueError, match=r"its Jacobian is NaN or inf at the parameters \{'a': 0\.0\} \(the start\)"):
        calibrate(kinked, space, [_curve()], method="gauss-newton", iterations=2)
    with pytest.raises(ValueError, match=r"its gradient is NaN or inf at the parameters \{'a': 0\.0\} \(iteration 0\)"):
        calibrate(kinked, space, [_curve()], method="optax", iterations=2)


@pytest.mark.parametrize("field", ["weight", "scale"])
@pytest.mark.parametrize("bad", [INF, NAN, 0.0, -1.0])
def test_curve_weight_and_scale_must_be_finite_and_positive(field, bad):
    with pytest.raises(ValueError, match=rf"Curve 'y': {field} must be finite and > 0"):
        _curve(**{field: bad})


def test_differentiable_triaxial_refuses_a_negative_rate_when_concrete():
    from jaxdem.calibrate.labtest import drained_triaxial_curves

    with pytest.raises(ValueError, match=r"^axial_rate must be finite and > 0 1/s"):
        drained_triaxial_curves(None, None, 20.0, -6.0, 200, 200, 50)
    with pytest.raises(ValueError, match=r"^n_shear must be a positive multiple of record_every \(50\)"):
        drained_triaxial_curves(None, None, 20.0, 6.0, 200, 120, 50)
