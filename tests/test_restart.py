"""Results files written as the run goes: round trip, checkpoint/restart bit-identity, and a SIGKILL mid-run."""

import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
import xarray as xr

import jaxdem as jd
from jaxdem import config, io, job, scenes

FIELDS = ["position", "velocity", "angular_velocity", "energy", "contacts", "wall_force"]


def _cfg(steps, every=50, chunk=2, **extra):
    # capacity_multiplier = 1 and tables sized for the lattice (0), not the settled bed: the packing densifies, the
    # neighbour list overflows and is reallocated mid-run
    return config.validate({"particles": {"kind": "settle", "size": 3}, "time": {"steps": steps},
                            "record": {"fields": FIELDS, "every": every, "chunk": chunk},
                            "neighbours": {"capacity_multiplier": 1.0, "row_capacity": 0, "pair_capacity": 0}, **extra})


def _leaves(sim):
    return jax.tree_util.tree_flatten_with_path(sim)[0]


def _assert_same_file(a, b):
    assert set(a.variables) == set(b.variables)
    for name in a.variables:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    sim, path = job.run(_cfg(1200), out=tmp_path_factory.mktemp("full"), progress=False)
    return sim, path


def test_streamed_file_round_trips_every_recorded_field(tmp_path):
    system, state, search = scenes.settle(2, track_energy=True)
    sim = jd.init(system, state, search)
    with io.ResultsWriter(tmp_path / "r.h5", state) as writer:
        sim, traj = jd.run(system, sim, 300, record_every=50, record=FIELDS, records_per_chunk=2, callback=writer.append)
    ds = xr.open_dataset(tmp_path / "r.h5", engine="h5netcdf")  # plain xarray reads it
    np.testing.assert_array_equal(ds["time"].values, traj.time)
    np.testing.assert_array_equal(ds["step"].values, traj.step)
    for name, value in traj.fields.items():
        np.testing.assert_array_equal(ds[name].values, value, err_msg=name)
    assert ds["position"].attrs["units"] == "m" and ds["contact_force"].attrs["units"] == "N"
    assert ds.attrs["jaxdem_version"] == jd.__version__ and ds.attrs["git_revision"]


def test_restart_is_bit_identical(uninterrupted, tmp_path):
    """1200 steps in one go == 600 steps, then `resume` for 600 more (float64): every array in the
    file and every leaf of the final SimState (positions, contact history, neighbour list, ledger)."""
    full_sim, full_path = uninterrupted
    half_sim, path = job.run(_cfg(600), out=tmp_path, progress=False)
    scene = config.build(_cfg(600))
    assert full_sim.neighbours.idx.shape[1] > scene.search.allocate(scene.state.position).idx.shape[1], "the list was reallocated"
    sim, _ = job.resume(path, extra_steps=600, progress=False)
    for (key, a), (_, b) in zip(_leaves(sim), _leaves(full_sim)):
        np.testing.assert_array_equal(a, b, err_msg=jax.tree_util.keystr(key))
    _assert_same_file(io.open(path), io.open(full_path))
    assert int(io.open(path).attrs["planned_steps"]) == 1200


def test_sigkill_mid_run_keeps_every_completed_chunk(uninterrupted, tmp_path):
    _, full_path = uninterrupted
    reference = io.open(full_path)
    cfg = tmp_path / "long.toml"
    cfg.write_text('[particles]\nkind = "settle"\nsize = 3\n[time]\nsteps = 1000000\n[neighbours]\ncapacity_multiplier = 1.0\nrow_capacity = 0\npair_capacity = 0\n'
                   f'[record]\nfields = {FIELDS!r}\nevery = 50\nchunk = 2\n[output]\ndir = "{tmp_path}"\nname = "killed"\n'.replace("'", '"'))
    proc = subprocess.Popen([sys.executable, "-m", "jaxdem.cli", "run", str(cfg), "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    path = tmp_path / "killed.h5"
    deadline = time.time() + 240
    records = 0
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
        if path.exists():
            try:
                with io.open(path) as ds:
                    records = ds.sizes["time"]
            except OSError:  # created but not yet switched to SWMR: try again
                continue
            if records >= 4:
                break
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with pytest.raises(OSError, match="already open for write"):
        xr.open_dataset(path, engine="h5netcdf")  # HDF5's flag: plain xarray refuses ...
    ds = io.open(path)  # ... jaxdem.open reads it
    n = ds.sizes["time"]
    assert n >= 4 and n % 2 == 0, "whole chunks only"
    np.testing.assert_array_equal(ds["step"].values, 50 * np.arange(1, n + 1))
    m = min(n, reference.sizes["time"])
    for name in reference.data_vars:
        ref, got = reference[name].values[:m], ds[name].values[:m]
        if name.startswith("contact_"):  # the reference's list grew later: its extra slots are empty here
            k = got.shape[2]
            assert np.all(ref[:, :, k:] == (-1 if name == "contact_index" else 0)), name
            ref = ref[:, :, :k]
        np.testing.assert_array_equal(got, ref, err_msg=name)
    ds.close()
    # resuming rewrites it into a clean file that restarts exactly at its last checkpoint
    writer, arrays, static, attrs = io.ResultsWriter.resume(path)
    writer.close()
    ckpt = io.read_checkpoint(path)
    with xr.open_dataset(path, engine="h5netcdf") as clean:
        assert clean.sizes["time"] == ckpt["records"] >= n - 2
        assert int(clean["step"][-1]) == ckpt["step"]
    scene = config.build(_cfg(ckpt["step"]))
    sim = jd.init(scene.system, scene.state, scene.search)
    sim, _ = jd.run(scene.system, sim, ckpt["step"], record_every=50, record=(), records_per_chunk=2)
    restored = io.restore(jd.init(scene.system, scene.state, scene.search, check=False), arrays, static)
    for (key, a), (_, b) in zip(_leaves(restored), _leaves(sim)):
        np.testing.assert_array_equal(a, b, err_msg=jax.tree_util.keystr(key))
