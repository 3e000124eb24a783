"""The command line's main job and the results file round trip."""

import re
from pathlib import Path

import numpy as np

import jaxdem as jd
from jaxdem import cli, io, scenes


def test_run_writes_results_and_picture(tmp_path):
    assert cli.main(["run", "--size", "2", "--steps", "200", "--records", "4", "--out", str(tmp_path)]) == 0
    ds = io.open(tmp_path / "settle.h5")
    assert ds.sizes["particle"] == 16 and ds.sizes["time"] == 4
    assert ds["position"].attrs["units"] == "m"
    np.testing.assert_allclose(ds["time"].values, np.arange(1, 5) * 50 * 1e-5)
    assert (tmp_path / "settle.png").stat().st_size > 10_000


def test_recorded_fields_round_trip(tmp_path):
    system, state, search = scenes.settle(2, track_energy=True)
    sim = jd.init(system, state, search)
    sim, traj = jd.run(system, sim, 100, record_every=25, record=("position", "velocity", "angular_velocity", "energy", "wall_force"))
    path = io.write(io.to_dataset(traj, sim.state), tmp_path / "r.h5")
    ds = io.open(path)
    for name, value in traj.fields.items():
        np.testing.assert_array_equal(ds[name].values, value)


def test_settle_initial_state_is_the_peers_one():
    pos, vel, width = scenes.settle_lattice(8)
    assert pos.shape == (1024, 3) and width == 8 * 2.2e-3
    np.testing.assert_allclose(pos[0], [1.1e-3, 1.1e-3, 1.1e-3])
    # numpy default_rng(1008), first draw of gen_init.py
    np.testing.assert_allclose(vel[0], np.random.default_rng(1008).uniform(-0.01, 0.01, 3))


def test_readme_example_runs():
    src = (Path(__file__).parents[1] / "README.md").read_text()
    code = re.findall(r"```python\n(.*?)```", src, re.S)[0]
    env = {}
    exec(compile(code, "README.md", "exec"), env)
    np.testing.assert_allclose(float(env["jax"].grad(env["rebound"])(0.6)), 0.2, rtol=0.05)


def test_config_file_run_info_plot_resume(tmp_path, capsys):
    cfg = tmp_path / "run.toml"
    cfg.write_text('title = "small"\n[particles]\nkind = "settle"\nsize = 2\n[time]\nsteps = 100\n[record]\ncount = 2\n')
    assert cli.main(["run", str(cfg), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    path = tmp_path / "o" / "small.h5"
    with io.open(path) as ds:
        assert ds.sizes["time"] == 2
    assert (tmp_path / "o" / "small.png").exists() and (tmp_path / "o" / "jaxdem.log").exists()
    assert cli.main(["info", str(path)]) == 0
    assert "checkpoint at step 100 of 100 planned; 2 records" in capsys.readouterr().out
    assert cli.main(["plot", str(path), "--frame", "0", "--out", str(tmp_path / "f0.png")]) == 0
    assert (tmp_path / "f0.png").stat().st_size > 10_000
    assert cli.main(["resume", str(path), "--steps", "100", "--quiet"]) == 0
    with io.open(path) as ds:
        np.testing.assert_array_equal(ds["step"].values, [50, 100, 150, 200])
    import pytest

    with pytest.raises(SystemExit, match="extra_steps must be a multiple of the record interval"):
        cli.main(["resume", str(path), "--steps", "7"])
