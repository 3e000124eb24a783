"""Scene configs: the default scene, the shipped configs, and an error naming the key for each bad input."""

import json
import logging
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import cli, config, io, job, scenes

CONFIGS = Path(__file__).parents[1] / "configs"


def test_default_config_is_the_settle_scene_and_the_shipped_file():
    built = config.build(config.validate({}))
    system, state, search = scenes.settle(5, track_energy=True)  # the default records energy
    for a, b in zip(jax.tree.leaves(built.state), jax.tree.leaves(state)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves(built.system), jax.tree.leaves(system)):
        np.testing.assert_array_equal(a, b)
    assert jax.tree.structure(built.system) == jax.tree.structure(system)  # same laws and static switches
    assert (built.search.box, built.search.skin, built.search.cutoff) == (search.box, search.skin, search.cutoff)
    assert built.stages == [("run", 10_000, {})] and built.record_every == 500
    shipped = config.build(config.load(CONFIGS / "settle.toml"))  # spells out the defaults
    assert (shipped.stages, shipped.record_every, float(shipped.system.dt)) == (built.stages, built.record_every, 1e-5)
    for a, b in zip(jax.tree.leaves((shipped.state, shipped.system)), jax.tree.leaves((built.state, built.system))):
        np.testing.assert_array_equal(a, b)


def test_settle_lattice_tables_are_sized_for_the_settled_bed():
    """The settle lattice's end state is a settled bed: its rows and pair table are sized for it from the start
    (what the default scene's fall would reach by two reallocations); the config's own sizes win; 0 grows them
    from the lattice's; a negative size names the key."""
    n = 2 * 5**3
    search = config.build(config.validate({})).search
    assert (search.min_row, search.pair_capacity, search.wall_capacity) == (scenes.SETTLED_ROW_CAPACITY, int(np.ceil(3.75 * n)), 0)
    assert search.min_cell == scenes.SETTLED_CELL_CAPACITY
    assert config.build(config.validate({"neighbours": {"cell_capacity": 9}})).search.min_cell == 9
    nbrs = search.allocate(jnp.asarray(config.build(config.validate({})).state.position))
    assert nbrs.idx.shape[1] >= scenes.SETTLED_ROW_CAPACITY and nbrs.pairs.capacity == int(np.ceil(3.75 * n))
    own = config.build(config.validate({"neighbours": {"row_capacity": 12, "pair_capacity": 700, "wall_capacity": 90}})).search
    assert (own.min_row, own.pair_capacity, own.wall_capacity) == (12, 700, 90)
    grown = config.build(config.validate({"neighbours": {"row_capacity": 0, "pair_capacity": 0}})).search
    assert (grown.min_row, grown.pair_capacity) == (scenes.settle(5)[2].min_row, 0)
    lattice = config.build(config.validate({"particles": {"kind": "lattice", "shape": [4, 4, 4], "spacing": 2.2e-3, "radius": 1e-3}})).search
    assert (lattice.min_row, lattice.pair_capacity, lattice.min_cell) == (0, 0, 0)  # other kinds: grown as before
    with pytest.raises(config.ConfigError, match=r"neighbours\.pair_capacity"):
        config.validate({"neighbours": {"pair_capacity": -1}})


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.toml")))
def test_shipped_configs_build(name):
    scene = config.build(config.load(CONFIGS / f"{name}.toml"))
    if scene.config.lab is None:
        assert scene.n_steps > 0 and scene.n_steps % scene.record_every == 0
    else:  # a lab test: a periodic cell or a wall box, no gravity, local damping
        assert (scene.state.cell is not None) != (scene.state.walls is not None)
        assert scene.system.gravity is None and scene.system.damping is not None


def test_impact_config_gives_the_requested_restitution(tmp_path, caplog):
    """configs/impact.toml end to end: Hertz impact with e = 0.7 at dt = 0.05 of the stable step (the log says so)."""
    cfg = config.load(CONFIGS / "impact.toml")
    with caplog.at_level(logging.INFO, logger="jaxdem"):
        sim, path = job.run(cfg, out=tmp_path, progress=False)
    assert "(0.05 of the stable step" in caplog.text and "the Hertz spring's)" in caplog.text
    ds = io.open(path)
    v = ds["velocity"].values[:, :, 0]
    assert np.all(v[-1, 0] < 0) and v[-1, 1] > 0, "the spheres must have separated"
    np.testing.assert_allclose((v[-1, 1] - v[-1, 0]) / 0.2, 0.7, rtol=2e-3)
    assert ds.attrs["title"] == "impact" and "git_revision" in ds.attrs


def test_bonded_pair_config_oscillates_at_the_bond_stiffness_and_breaks_at_its_strength(tmp_path):
    """configs/bonded_pair.toml end to end: two touching spheres pulled apart at v_rel stretch their parallel bond
    (k = kbar_n pi R_b^2, on m*) by v_rel sqrt(m*/k) and are pulled back; with a tensile strength at half the bond
    stress of that stretch the bond breaks at a stretch delta_b and they separate at v_rel sqrt(1 - (delta_b/delta_max)^2)."""
    raw = tomllib.loads((CONFIGS / "bonded_pair.toml").read_text())
    scene = config.build(config.validate(raw))
    assert scene.bonds.count == 1 and type(scene.system.bonds).__name__ == "ParallelBond"
    sim, path = job.run(config.validate(raw), out=tmp_path, progress=False)
    x = io.open(path)["position"].values[:, :, 0]
    m_eff = float(scene.state.mass[0]) / 2
    k = 1e10 * np.pi * 1e-3**2
    v_rel, r = 0.02, 1e-3
    stretch = x[:, 1] - x[:, 0] - 2 * r
    delta_max = v_rel * np.sqrt(m_eff / k)
    np.testing.assert_allclose(stretch.max(), delta_max, rtol=2e-3)
    assert stretch[-1] < 0.5 * delta_max and int(sim.bonds.broken) == 0  # pulled back, still bonded
    sigma_max = k * delta_max / (np.pi * r**2)
    raw["bonds"]["tensile_strength"] = 0.5 * sigma_max
    sim, path = job.run(config.validate(raw), out=tmp_path / "weak", progress=False)
    ds = io.open(path)
    x, v = ds["position"].values[:, :, 0], ds["velocity"].values[:, :, 0]
    stretch = x[:, 1] - x[:, 0] - 2 * r
    assert int(sim.bonds.broken) == 1 and stretch[-1] > 3 * delta_max  # broken: they fly apart
    released = v[-1, 1] - v[-1, 0]
    np.testing.assert_allclose(released, v_rel * np.sqrt(1 - 0.5**2), rtol=0.03)  # the break lands within one step of 0.5 delta_max


def test_box_compression_stages_move_the_top_wall(tmp_path):
    from jaxdem import vtk

    cfg = config.validate({
        "output": {"vtk": True},
        "particles": {"kind": "lattice", "shape": [3, 3], "radius": 1e-3, "spacing": 2.5e-3},
        "walls": {"lower": [0.0, 0.0], "upper": [7.5e-3, 9e-3]},
        "gravity": [0.0, -9.81],
        "record": {"fields": ["position", "wall_position", "wall_force"], "every": 100},
        "stages": [{"name": "settle", "steps": 200}, {"name": "press", "steps": 300, "walls": [{"index": 3, "velocity": [0.0, -0.002]}]}],
    })
    sim, path = job.run(cfg, out=tmp_path, progress=False)
    ds = io.open(path)
    top = ds["wall_position"].values[:, 3, 1]
    dt = float(ds.attrs["dt"])
    np.testing.assert_allclose(top[:2], 9e-3)  # settle: the lid stays
    np.testing.assert_allclose(top[2:], 9e-3 - 0.002 * dt * (ds["step"].values[2:] - 200), rtol=1e-12)
    last = vtk.read(tmp_path / "vtk" / "settle" / f"particles_{ds.sizes['time'] - 1:05d}.vtp")  # output.vtk: ParaView files
    np.testing.assert_allclose(last["points"][:, :2], ds["position"].values[-1])
    assert (tmp_path / "vtk" / "settle" / "particles.pvd").exists()


BONDS = {"normal_stiffness": 1e10, "shear_stiffness": 4e9, "tensile_strength": 1e6, "shear_strength": 1e6}
PAIR = {"kind": "explicit", "position": [[0.0, 0.0, 0.0], [2e-3, 0.0, 0.0]], "radius": 1e-3}
BAD = [
    ({"materials": {"younq": 1.0}}, r"materials\.younq: unknown key; allowed: young, poisson, density, friction, restitution"),
    ({"particles": {"kind": "lattice", "shape": [2, 2], "radius": 1e-3, "spacing": 3e-3, "seeds": 1}}, r"particles\.seeds: unknown key; allowed: kind, shape"),
    ({"stages": [{"name": "a", "steps": 10, "walls": [{"index": 0, "velocity": [0.0, 0.0, 0.0], "speed": 1.0}]}]}, r"stages\.0\.walls\.0\.speed: unknown key; allowed: index, velocity"),
    ({"time": {"dt": "fast"}}, r"time\.dt: Input should be a valid number; got 'fast'"),
    ({"particles": {"kind": "settle", "size": 2.5}}, r"particles\.size: Input should be a valid integer; got 2\.5"),
    ({"particles": {"kind": "lattice", "shape": [2, 2]}}, r"particles\.radius: missing \(required\)"),
    ({"stages": [{"steps": 10}]}, r"stages\.0\.name: missing"),
    ({"materials": {"poisson": 0.6}}, r"materials\.poisson: must be in \(-1, 0\.5\) \(every entry\); got 0\.6"),
    ({"materials": {"restitution": [0.5, 0.0]}}, r"materials\.restitution: must be in \(0, 1\]"),
    ({"materials": {"young": -1.0}}, r"materials\.young: must be > 0 Pa"),
    ({"materials": {"friction": -0.1}}, r"materials\.friction: must be finite and >= 0"),
    ({"particles": {"kind": "explicit", "position": [[0.0, 0.0, 0.0]], "radius": -1.0}}, r"particles\.radius: Input should be greater than 0"),
    ({"precision": 16}, r"precision: Input should be 32 or 64; got 16"),
    ({"contact": {"normal": "linear"}}, r"contact\.stiffness: required with normal = 'linear'"),
    ({"contact": {"normal": "hooke"}}, r"contact\.normal: Input should be 'hertz', 'linear' or 'thornton'"),
    ({"time": {"dt": 1e-5, "dt_fraction": 0.1}}, r"time\.dt_fraction: give 'dt' or 'dt_fraction', not both"),
    ({"time": {"dt_fraction": 1.5}}, r"time\.dt_fraction: Input should be less than 1"),
    ({"record": {"fields": ["pos"]}}, r"record\.fields\.0: Input should be 'position'"),
    ({"particles": {"kind": "blob"}}, r"particles: .*'blob'.*expected tags: 'settle', 'lattice', 'explicit', 'random', 'file'"),
    ({"particles": {"kind": "random", "count": 9, "size": {"kind": "uniform", "r_min": 1e-3}, "lower": [0.0] * 3, "upper": [1.0] * 3}},
     r"particles\.size\.r_max: required for a uniform distribution"),
    ({"particles": {"kind": "random", "count": 9, "size": {"kind": "gauss"}, "lower": [0.0] * 3, "upper": [1.0] * 3}},
     r"particles\.size\.kind: Input should be 'monodisperse', 'uniform', 'lognormal' or 'grading'; got 'gauss'"),
    ({"stages": [{"name": "a", "steps": 10}], "time": {"steps": 10}}, r"stages: with \[\[stages\]\]"),
    ({"bonds": {"normal_stiffness": 1e10}}, r"bonds\.shear_stiffness: missing \(required\)"),
    ({"bonds": BONDS, "contact": {"tangential": "none"}}, r"bonds: need rotation"),
    ({"bonds": BONDS, "record": {"fields": ["position", "energy"]}}, r"record\.fields: 'energy' is not booked with bonds yet"),
]


_GAS = {"kind": "random", "periodic": True, "count": 40, "size": {"kind": "uniform", "r_min": 0.8e-3, "r_max": 1.2e-3},
        "lower": [0.0, 0.0], "upper": [0.02, 0.02]}
_ISO = {"test": "isotropic", "stress": 200.0}
BAD += [
    ({"particles": _GAS, "lab": {"stages": [_ISO]}, "stages": [{"name": "a", "steps": 10}]}, r"stages: a lab test is loaded by lab\.stages"),
    ({"particles": _GAS, "lab": {"stages": [_ISO]}, "gravity": [0.0, -9.81]}, r"gravity: lab tests run without gravity"),
    ({"particles": {**_GAS, "periodic": False}, "lab": {"stages": [_ISO]}}, r"lab: needs exactly one boundary"),
    ({"particles": {**_GAS, "periodic": False}, "walls": {"lower": [0.0, 0.0], "upper": [0.02, 0.02]},
      "lab": {"stages": [{"test": "simple_shear", "strain": 0.1}]}}, r"lab: a simple_shear stage needs a periodic cell"),
    ({"particles": _GAS, "lab": {"stages": [{"test": "isotropic"}]}}, r"lab\.stages\.0\.stress: an isotropic stage needs the target"),
    ({"particles": _GAS, "lab": {"stages": [{"test": "drained_triaxial"}]}}, r"lab\.stages\.0\.strain: a drained_triaxial stage needs the strain"),
    ({"particles": _GAS, "lab": {"stages": [{"test": "oedometric", "strain": 0.1, "friction": 0.1}]}}, r"friction: only an isotropic"),
    ({"particles": _GAS, "lab": {"stages": [{"test": "constant_volume", "strain": 0.1, "stress": 5.0}]}}, r"strain controlled on every axis"),
    ({"particles": _GAS, "lab": {"stages": [_ISO]}, "record": {"every": 10}}, r"record: a lab test records its own stress path"),
    ({"particles": _GAS, "lab": {"stages": []}}, r"lab\.stages: List should have at least 1 item"),
    ({"particles": {**_GAS, "lower": [0.001, 0.0]}, "lab": {"stages": [_ISO]}}, r"particles\.lower: a periodic cell starts at the origin"),
    ({"particles": _GAS, "lab": {"stages": [{"test": "triaxial", "strain": 0.1}]}}, r"lab\.stages\.0\.test: Input should be 'isotropic'"),
]


def test_lab_config_runs_end_to_end_through_the_cli(tmp_path, monkeypatch):
    """A 2D periodic lab config (40 disks): isotropic compaction, then a drained biaxial stage; one netCDF
    file per stage, written as each stage ends, and the stress-strain picture."""
    import xarray as xr

    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text("""
title = "tiny"
[particles]
kind = "random"
periodic = true
count = 40
size = { kind = "uniform", r_min = 0.8e-3, r_max = 1.2e-3 }
lower = [0.0, 0.0]
upper = [0.02, 0.02]
[materials]
young = 1.0e9
density = 2650.0
[time]
dt_fraction = 0.39
[lab]
record_every = 200
[[lab.stages]]
test = "isotropic"
stress = 200.0
friction = 0.1
strain_per_step = 5.0e-5
[[lab.stages]]
test = "drained_triaxial"
stress = 200.0
strain = 0.02
strain_per_step = 5.0e-5
""")
    assert cli.main(["run", "tiny.toml", "--quiet"]) == 0
    out = tmp_path / "jaxdem-output"
    iso = xr.open_dataset(out / "tiny.0-isotropic.nc", engine="h5netcdf").load()
    tri = xr.open_dataset(out / "tiny.1-drained_triaxial.nc", engine="h5netcdf").load()
    np.testing.assert_allclose(np.diagonal(iso.stress.values[-1]), 200.0, rtol=0.01)  # consolidated to the target
    assert float(iso.unbalanced_force_ratio[-1]) < 0.01 and iso.attrs["test"] == "isotropic"
    np.testing.assert_allclose(float(tri.axial_strain[-1]), 0.02, rtol=1e-9)  # 400 steps of 5e-5
    np.testing.assert_allclose(tri.stress.values[1:, 0, 0], 200.0, rtol=0.05)  # lateral stress held by the servo
    assert float(tri.q[-1]) > 0.2 * 200.0  # the sample carries a deviator
    assert json.loads(tri.attrs["config"])["lab"]["stages"][1]["strain"] == 0.02
    assert (out / "tiny.1-drained_triaxial.png").stat().st_size > 10_000


@pytest.mark.parametrize("data,message", BAD, ids=[str(i) for i in range(len(BAD))])
def test_bad_config_is_refused_naming_the_key(data, message):
    with pytest.raises(config.ConfigError, match=message):
        config.validate(data)


BAD_SCENES = [
    ({"gravity": [0.0, -9.81]}, r"gravity: needs 3 components"),
    ({"stages": [{"name": "a", "steps": 100, "walls": [{"index": 9, "velocity": [0.0, 0.0, 1.0]}]}]}, r"stages\.0\.walls\.index: wall 9 does not exist \(the scene has 5 walls\)"),
    ({"time": {"steps": 1000}, "record": {"every": 300}}, r"time\.steps: 1000 steps is not a multiple of record\.every \(300 steps\)"),
    ({"particles": {"kind": "file", "path": "/nonexistent.h5"}}, r"particles\.path: cannot open '/nonexistent\.h5'"),
    ({"particles": {"kind": "random", "count": 5000, "size": {"kind": "monodisperse", "radius": 1e-3}, "lower": [0.0] * 3, "upper": [0.01] * 3}},
     r"particles: random_packing placed \d+ of 5000 particles"),
    ({"time": {"dt": 1e-3}}, r"time\.dt: dt = 0\.001 s is above the stable limit"),
    ({"bonds": BONDS}, r"bonds\.gap: no two particles are within 0\.0 x the smaller radius"),  # the settle lattice: not touching
    ({"particles": PAIR, "gravity": "none", "bonds": {**BONDS, "law": "contact", "radius_ratio": 0.5}}, r"bonds\.radius_ratio: only for law = 'parallel'"),
    ({"particles": PAIR, "gravity": "none", "bonds": BONDS, "time": {"dt": 5e-5}},
     r"time\.dt: dt = 5e-05 s is above the stable limit .* \(ParallelBond: the stiffest bond spring"),
]


@pytest.mark.parametrize("data,message", BAD_SCENES, ids=[str(i) for i in range(len(BAD_SCENES))])
def test_unbuildable_scene_is_refused_naming_the_key(data, message, tmp_path):
    with pytest.raises((config.ConfigError, ValueError), match=message):
        cfg = config.validate({"particles": {"kind": "settle", "size": 2}, **data})
        scene = config.build(cfg)
        job.run(cfg, out=tmp_path, progress=False) if scene else None


def test_cli_reports_bad_files(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[materials]\npoisson = 0.7\n")
    with pytest.raises(SystemExit, match=r"bad\.toml: materials\.poisson: must be in"):
        cli.main(["run", str(cfg)])
    cfg.write_text("[materials\n")
    with pytest.raises(SystemExit, match="not valid TOML"):
        cli.main(["run", str(cfg)])
    with pytest.raises(SystemExit, match="no such config file"):
        cli.main(["run", str(tmp_path / "missing.toml")])
    # TOML is data: a string that looks like code stays a string
    cfg.write_text('title = "__import__(\'os\').system(\'touch pwned\')"\n[time]\nsteps = 1\n')
    assert config.load(cfg).title.startswith("__import__")
    assert not (tmp_path / "pwned").exists()
