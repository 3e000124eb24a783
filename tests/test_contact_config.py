"""The `contact` config section for the laws beyond Hertz-Mindlin, and bit-identical restart with their history."""

import jax
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import config, job

FIELDS = ["position", "velocity", "angular_velocity", "contacts", "wall_force"]


def _cfg(steps, contact):
    return config.validate({"particles": {"kind": "settle", "size": 3}, "time": {"steps": steps}, "contact": contact,
                            "record": {"fields": FIELDS, "every": 50, "chunk": 2}, "neighbours": {"capacity_multiplier": 1.0, "row_capacity": 0, "pair_capacity": 0}})


RICH = {"normal": "thornton", "yield_pressure": 2e5, "tangential": "mindlin_deresiewicz", "rolling": "spring", "rolling_friction": 0.2,
        "rolling_damping": 0.3, "twisting_friction": 0.1}


def test_contact_section_builds_the_composed_model():
    model = config.build(_cfg(50, RICH)).system.model
    assert isinstance(model.normal, jd.Thornton) and float(model.normal.yield_pressure) == 2e5
    assert isinstance(model.tangential, jd.MindlinDeresiewicz)
    assert isinstance(model.rolling, jd.RollingSpring) and float(model.rolling.twisting_friction) == 0.1
    assert model.history_width(3) == 10 + 1 + 4
    jiang = config.build(_cfg(50, {"rolling": "jiang", "shape_factor": 0.5})).system.model.rolling
    assert isinstance(jiang, jd.Jiang) and float(jiang.shape_factor) == 0.5
    assert isinstance(config.build(_cfg(50, {"rolling": "constant", "rolling_friction": 0.1})).system.model.rolling, jd.ConstantTorque)


@pytest.mark.parametrize("contact, message", [
    ({"normal": "thornton"}, "yield_pressure: required"),
    ({"rolling": "jiang"}, "shape_factor: required"),
    ({"rolling_friction": 0.1}, "set rolling"),
    ({"rolling": "spring", "rolling_friction": -0.1}, "rolling_friction"),
])
def test_bad_contact_section_names_the_key(contact, message):
    with pytest.raises(config.ConfigError, match=message):
        _cfg(50, contact)


def test_restart_with_extended_history_is_bit_identical(tmp_path):
    """Thornton + Mindlin-Deresiewicz + rolling spring: the wider per-slot history survives reallocation and restart."""
    full, _ = job.run(_cfg(800, RICH), out=tmp_path / "full", progress=False)
    _, path = job.run(_cfg(400, RICH), out=tmp_path / "half", progress=False)
    sim, _ = job.resume(path, extra_steps=400, progress=False)
    assert sim.history.shape[-1] == 15 and np.abs(np.asarray(sim.history)[..., 11:]).max() > 0
    for (key, a), (_, b) in zip(jax.tree_util.tree_flatten_with_path(sim)[0], jax.tree_util.tree_flatten_with_path(full)[0]):
        np.testing.assert_array_equal(a, b, err_msg=jax.tree_util.keystr(key))
