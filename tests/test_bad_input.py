"""Bad input gets a clear error naming the parameter (an audit's cases that gave a NaN, a silent wrong
answer or an internal traceback), and the edge cases that are not errors run."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import config

M = dict(young=1e7, poisson=0.3, density=2500.0, friction=0.5, restitution=0.5)
TWO = [[0.0, 0.0, 0.0], [2e-3, 0.0, 0.0]]


def mats(**kw):
    return jd.Materials.create(**{**M, **kw})


@pytest.mark.parametrize("build, message", [
    (lambda: jd.State.create(TWO, [1e-3, 1e-3, 1e-3], mats()), r"radius must have shape \(\) or \(1,\) or \(2,\)"),
    (lambda: jd.State.create(TWO + [[4e-3, 0, 0]], 1e-3, mats(), velocity=[[0.1, 0, 0], [0, 0, 0]]), r"velocity must have shape \(3,\) or \(1, 3\) or \(3, 3\)"),
    (lambda: jd.State.create(TWO, 1e-3, mats(), velocity=[0.1, 0]), r"velocity must have shape"),
    (lambda: jd.State.create([[0, 0], [2e-3, 0]], 1e-3, mats(), angular_velocity=[1.0, 2.0]), r"angular_velocity must have shape \(1,\) or \(1, 1\) or \(2, 1\)"),
    (lambda: jd.State.create(TWO, 1e-3, mats(young=[1e7, 1e7]), material=1.9), r"material must be integer indices"),
    (lambda: jd.State.create(TWO, 1e-3, mats(), driven=[True, False, True]), r"driven must have shape"),
    (lambda: jd.State.create(TWO, 1e-3, mats(), walls=jd.Planes.create([0, 0, -1e-3], [0, 0, 1], material=5)), r"walls.material must be an index in \[0, 1\)"),
    (lambda: jd.Planes.create([0, 0, 0], [0, 0, -1], material=-1), r"Planes.material must be an index >= 0"),
    (lambda: jd.Planes.create([0, 0, 0], [0, 0, np.inf]), r"Planes.normal must be finite"),
    (lambda: jd.Planes.create([0, 0, 0], [0, 0, 1], velocity=[0, 1.0]), r"Planes.velocity must have shape \(3,\)"),
    (lambda: jd.box_walls([0, 0], [1, 1, 1]), r"box_walls: lower and upper must be points of the same dimension"),
    (lambda: jd.box_walls([0, 0, 0], [1, -1, 1]), r"box_walls: upper must exceed lower"),
    (lambda: mats(restitution=[[0.5, 0.9], [0.1, 0.5]], young=[1e7, 1e7]), r"Materials.restitution as a pair table must be symmetric"),
    (lambda: mats(young=[1e7, 1e7], friction=[0.1, 0.2, 0.3]), r"Materials.friction must be a number, one value per material \(2,\)"),
    (lambda: mats(young=[1e7, 1e7], poisson=[0.3, 0.3, 0.3]), r"Materials.poisson must be a number or one value per material \(2,\)"),
    (lambda: mats(young=[[1e7, 1e7]]), r"Materials.young must be a number or one value per material"),
    (lambda: jd.NeighbourSearch.for_particles(np.asarray(TWO), [1e-3, 1e-3], skin=np.nan), r"skin must be finite and > 0"),
])
def test_construction_errors_name_the_parameter(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def _system(**kw):
    return jd.System(jd.ContactModel(jd.Hertz()), mats(), jnp.asarray(1e-7), **kw)


@pytest.mark.parametrize("system, message", [
    (_system(gravity=jnp.asarray([0.0, 0.0, jnp.nan])), r"System.gravity must be finite"),
    (_system(applied_force=jnp.full((2, 3), jnp.inf)), r"System.applied_force must be finite"),
    (jd.System(jd.ContactModel(jd.Hertz()), mats(), jnp.asarray([1e-7, 1e-7])), r"System.dt must be a number"),
    (jd.System(jd.ContactModel(jd.LinearSpringDashpot(stiffness=jnp.asarray(0.0))), mats(), jnp.asarray(1e-7)), r"LinearSpringDashpot.stiffness must be finite and > 0"),
    (jd.System(jd.ContactModel(jd.LinearSpringDashpot(stiffness=jnp.asarray(1e3)), jd.LinearCoulomb(stiffness_ratio=jnp.asarray(-1.0))), mats(),
               jnp.asarray(1e-7)), r"LinearCoulomb.stiffness_ratio must be finite and > 0"),
])
def test_init_refuses_non_finite_or_unphysical_system_inputs(system, message):
    with pytest.raises(ValueError, match=message):
        jd.init(system, jd.State.create(TWO, 1e-3, mats()))


def test_a_nan_wall_velocity_is_refused_by_init():
    walls = jd.Planes.create([0, 0, -2e-3], [0, 0, 1])
    state = jd.State.create(TWO, 1e-3, mats(), walls=walls)
    bad = state.replace(walls=state.walls.replace(velocity=state.walls.velocity.at[0, 0].set(jnp.nan)))
    with pytest.raises(ValueError, match=r"Planes.velocity must be finite"):
        jd.init(_system(), bad)


def test_run_arguments_are_checked():
    sim = jd.init(_system(), jd.State.create(TWO, 1e-3, mats()))
    for kw, message in [(dict(record_every=0), r"record_every must be a positive integer"), (dict(record_every=2.5), r"record_every must be a positive integer"),
                        (dict(records_per_chunk=-1), r"records_per_chunk must be a positive integer"),
                        (dict(record="position"), r"record must be a sequence of field names, e.g. \('position',\)"),
                        (dict(record=("wall_force",)), r"record: \['wall_force'\] need walls")]:
        with pytest.raises(ValueError, match=message):
            jd.run(_system(), sim, 10, **kw)
    for args, message in [((-3,), r"n_steps must be an integer >= 0"), ((10, -2), r"checkpoint_every must be a positive integer"),
                          ((10, 0), r"checkpoint_every must be a positive integer")]:
        with pytest.raises(ValueError, match=message):
            jd.rollout(_system(), sim, *args)


def test_a_single_free_particle_falls_and_a_linear_scene_without_contacts_asks_for_dt():
    """No contact can form: no spring limits dt (Hertz still has its Rayleigh step for recommended_step)."""
    state = jd.State.create([[0.0, 0.0, 0.0]], 1e-3, mats())
    system = _system(gravity=jnp.asarray([0.0, 0.0, -9.81])).replace(dt=jnp.asarray(1e-4))
    assert jd.stable_step(system, state) == np.inf
    sim, _ = jd.run(system, jd.init(system, state), 100)
    np.testing.assert_allclose(float(sim.state.position[0, 2]), -0.5 * 9.81 * 0.01**2, rtol=1e-12)  # Verlet is exact here
    assert np.isfinite(jd.recommended_step(system, state))
    linear = system.replace(model=jd.ContactModel(jd.LinearSpringDashpot(stiffness=jnp.asarray(1e3))))
    with pytest.raises(ValueError, match=r"no contact can form in this scene .* give dt explicitly"):
        jd.recommended_step(linear, state)


@pytest.mark.parametrize("data, message", [
    ({"stages": [{"name": "a", "steps": 20, "walls": [{"index": 1, "velocity": [float("nan"), 0.0, 0.0]}]}]}, r"stages\.0\.walls\.0\.velocity\.0: Input should be a finite number"),
    ({"gravity": [0.0, 0.0, float("inf")]}, r"gravity\.2: Input should be a finite number"),
    ({"time": {"duration": float("inf"), "dt": 1e-5}}, r"time\.duration: Input should be a finite number"),
    ({"contact": {"rolling": "spring", "rolling_friction": 0.1}, "record": {"fields": ["position", "energy"]}},
     r"record\.fields: 'energy' is not booked for the contact model"),
])
def test_config_refuses_non_finite_values_and_unbooked_energy(data, message):
    with pytest.raises(config.ConfigError, match=message):
        config.validate(data)


def test_a_rolling_config_with_the_default_fields_drops_energy():
    cfg = config.validate({"contact": {"rolling": "constant", "rolling_friction": 0.1}})
    assert "energy" not in cfg.record.fields and "position" in cfg.record.fields
    assert config.validate({"materials": {"young": [1e9, float("inf")]}}).materials.young[1] == np.inf  # rigid walls stay allowed


def test_cli_flags_replace_the_keys_they_stand_for():
    """`--steps`, `--dt`, `--records` on a config that gives duration, dt_fraction, every (the shipped impact.toml):
    the flag's key replaces the file's alternative instead of being refused as 'not both'."""
    from types import SimpleNamespace

    from jaxdem import cli

    args = SimpleNamespace(size=None, steps=100, dt=1e-7, records=4, precision=None, out=None)
    data = {"time": {"dt_fraction": 0.1, "duration": 1e-3}, "record": {"every": 10, "fields": ["position"]}}
    merged = cli._merge(cli._without_alternatives(data, args), cli._overrides(args))
    assert merged["time"] == {"steps": 100, "dt": 1e-7} and merged["record"] == {"fields": ["position"], "count": 4}
    config.validate(merged)


def test_config_wall_and_lattice_errors_name_their_keys():
    with pytest.raises(config.ConfigError, match=r"walls\.planes\.0: Planes\.normal must be a non-zero vector"):
        config.build(config.validate({"walls": {"planes": [{"point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 0.0]}]}}))
    with pytest.raises(config.ConfigError, match=r"particles\.spacing: 0\.0015 m puts neighbouring spheres .* into each other"):
        config.validate({"particles": {"kind": "lattice", "shape": [2, 2, 2], "spacing": 1.5e-3, "radius": 1e-3}})
