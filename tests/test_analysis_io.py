"""The measures read a SimState, a Trajectory, a Dataset and a results file alike; VTK export
and the plots work on a real (short) run."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
import jaxdem.analysis as da
from jaxdem import io, plot, vtk


@pytest.fixture(scope="module")
def run2d():
    """42 frictional disks jammed in a box (a perturbed triangular packing, slightly too big for it)
    under gravity and a moving top wall; 3 records with contacts and wall forces."""
    rng = np.random.default_rng(4)
    rows, cols, radius = 7, 6, 1e-3
    j, i = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    x = np.c_[(i.ravel() + 0.5 * (j.ravel() % 2)) * 2 * radius + radius, j.ravel() * np.sqrt(3) * radius + radius] * 0.995
    r = radius * (1 + 0.02 * rng.random(len(x)))
    upper = np.array([(cols + 0.5) * 2 * radius, (rows - 1) * np.sqrt(3) * radius + 2 * radius]) * 0.995
    walls = jd.box_walls(np.zeros(2), upper)
    walls = walls.replace(velocity=walls.velocity.at[3].set([0.0, -0.01]))
    mats = jd.Materials.create(5e6, 0.3, 2500.0, friction=0.5, restitution=0.5)
    state = jd.State.create(x, r, mats, walls=walls)
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(2e-6), gravity=jnp.asarray([0.0, -9.81]))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(x, r, box=upper))
    record = ("position", "velocity", "angular_velocity", "contacts", "wall_force", "wall_position")
    sim, traj = jd.run(system, sim, 300, record_every=100, record=record)
    return system, sim, traj


def test_state_trajectory_dataset_and_file_agree(run2d, tmp_path):
    system, sim, traj = run2d
    from_traj = da.frames(traj, sim.state)
    assert from_traj.unique.sum() > 80  # a real contact network
    from_sim = da.frames(sim, system)
    ds = io.to_dataset(traj, sim.state)
    path = io.write(ds, tmp_path / "run.h5")
    from_ds, from_file = da.frames(ds), da.frames(path)
    reference = da.stress(from_traj)
    assert reference.stress.dims == ("time", "i", "j") and reference.sizes["time"] == 3
    assert reference.p.attrs["units"] == "N/m" and reference.attrs["convention"] == "compression positive"
    for other in (from_ds, from_file):
        np.testing.assert_allclose(da.stress(other).stress.values, reference.stress.values, rtol=1e-12)
        np.testing.assert_allclose(da.boundary_stress(other).stress.values, da.boundary_stress(from_traj).stress.values, rtol=1e-12)
    # the SimState is the last frame, with its tangential history: the same forces
    last = da.stress(from_sim)
    assert last.stress.dims == ("i", "j")
    np.testing.assert_allclose(last.stress.values, reference.stress.values[-1], rtol=1e-10)
    np.testing.assert_allclose(da.fabric(from_sim).fabric.values, da.fabric(from_file).fabric.values[-1], rtol=1e-12)
    # every measure runs on the real records and names its dimensions
    for measure, dims in ((da.particle_stress, {"time", "particle", "i", "j"}), (da.coordination, {"time", "particle"}),
                          (da.rose, {"time", "angle"}), (da.force_distribution, {"time", "force_ratio"}),
                          (da.strong_weak, {"time", "network", "i", "j"}), (da.contact_graph, {"time"}),
                          (da.best_fit_strain, {"time", "i", "j", "principal"})):
        out = measure(from_file)
        assert dims <= set(out.dims), measure.__name__
        assert all(np.all(np.isfinite(v.values)) for v in out.data_vars.values() if v.dtype.kind == "f"), measure.__name__
    po = da.porosity(from_file, bins=2)
    assert set(po.cell_porosity.dims) == {"time", "cell_x", "cell_y"} and 0 < float(po.porosity[-1]) < 1
    # the jammed sample pushes on its walls: compression positive in both stress measures
    assert np.all(da.boundary_stress(from_file).p.values > 0) and np.all(reference.p.values > 0)
    # exact balance: V sigma_LW = V sigma_boundary(contact points) + sum_p F_p (x) (x_p - c), with F_p the
    # net contact force on p (inertia and gravity of the still-moving disks), wall friction included
    at_contacts = da.boundary_stress(from_file, at_contacts=True)
    lower, upper = from_file.box()
    net = np.sum(np.where(from_file.in_contact[..., None], from_file.contact_force, 0), axis=2)
    net = net + np.sum(np.where(from_file.wall_in_contact[..., None], from_file.wall_contact_force, 0), axis=2)
    moment = np.einsum("tni,tnj->tij", net, from_file.position - 0.5 * (lower + upper)[:, None])
    v = reference.volume.values[:, None, None]
    np.testing.assert_allclose(v * reference.stress.values, v * at_contacts.stress.values + moment,
                               atol=1e-12 * np.abs(v * reference.stress.values).max())


def test_frames_need_what_they_measure(run2d):
    _, sim, traj = run2d
    positions_only = jd.Trajectory(traj.time, traj.step, {"position": traj["position"]})
    f = da.frames(positions_only, sim.state)
    assert da.best_fit_strain(f).sizes["time"] == 3  # positions are enough for strain
    with pytest.raises(ValueError, match="record 'contacts'"):
        da.fabric(f)
    with pytest.raises(ValueError, match="needs a State"):
        da.frames(traj)
    with pytest.raises(ValueError, match="needs the System"):
        da.frames(sim)


def test_vtk_round_trip(run2d, tmp_path):
    _, sim, traj = run2d
    f = da.frames(traj, sim.state)
    out = vtk.write_frames(tmp_path / "vtk", f)
    import xml.etree.ElementTree as ET

    listed = [d.get("file") for d in ET.parse(out["particles"]).getroot().iter("DataSet")]
    assert listed == [f"particles_{t:05d}.vtp" for t in range(3)]
    parts = vtk.read(tmp_path / "vtk" / "particles_00002.vtp")
    np.testing.assert_array_equal(parts["points"][:, :2], f.position[2])
    np.testing.assert_array_equal(parts["radius"], f.radius)
    np.testing.assert_array_equal(parts["angular_velocity"][:, 2], f.angular_velocity[2, :, 0])
    stress = da.particle_stress(f).stress.values[2]
    np.testing.assert_allclose(parts["stress"].reshape(-1, 3, 3)[:, :2, :2], stress, rtol=1e-15)
    lines = vtk.read(tmp_path / "vtk" / "contacts_00002.vtp")
    mask = f.unique[2]
    assert len(lines["offsets"]) == mask.sum()
    pairs = lines["connectivity"].reshape(-1, 2)
    assert np.all(pairs[:, 0] < pairs[:, 1])
    np.testing.assert_allclose(lines["normal_force"], f.normal_force[2][mask], rtol=1e-15)


def test_plots_draw_real_data(run2d, tmp_path):
    _, sim, traj = run2d
    f = da.frames(traj, sim.state)
    x, r = f.position[-1], f.radius
    paths = [
        plot.particles(x, r, f.angular_velocity[-1, :, 0], tmp_path / "spin.png", symmetric=True, label="w"),
        plot.vectors(x, f.velocity[-1], r, tmp_path / "v.png"),
        plot.force_network(f, -1, tmp_path / "net.png"),
        plot.rose(da.rose(f), tmp_path / "rose.png"),
        plot.stress_path(da.stress(f).p, da.stress(f).q, tmp_path / "path.png"),
        plot.stress_strain(np.arange(3), {"q/p": da.stress(f).ratio}, volumetric=np.zeros(3), path=tmp_path / "ss.png"),
        plot.fabric_evolution(np.arange(3), {"a": da.fabric(f).a}, {"Z": da.coordination(f).Z}, path=tmp_path / "fab.png"),
        plot.field_map(da.porosity(f, bins=3).cell_porosity.isel(time=-1), tmp_path / "por.png"),
        plot.force_distribution(da.force_distribution(f), tmp_path / "fd.png"),
    ]
    dl = da.delaunay_strain(f)
    paths.append(plot.strain_map(x, dl.vertices.values, dl.deviatoric.values[-1], tmp_path / "strain.png"))
    for p in paths:
        assert p.stat().st_size > 5_000, p
    # the force network draws one segment per contact, widths proportional to the normal force
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    plot.force_network(f, -1, ax=ax, walls=False)
    segments = sum(len(c.get_segments()) for c in ax.collections[1:])
    assert segments == f.unique[-1].sum()
    widths = np.concatenate([c.get_linewidths() for c in ax.collections[1:]])
    assert widths.max() == pytest.approx(4.0)
    plt.close(fig)
    # a 3D slice: only the spheres cut by the plane, drawn with their section radius
    centre, radius, idx, keep = plot.section(np.array([[0, 0, 0], [0, 0.5, 0], [0, 3.0, 0]]), np.ones(3), axis=1, at=0.0)
    np.testing.assert_allclose(radius, [1.0, np.sqrt(0.75)])
    assert idx.tolist() == [0, 1] and keep == (0, 2)
    np.testing.assert_allclose(centre, [[0, 0], [0, 0]])


def test_contact_index_decoded_as_float_with_nan_is_read_as_empty(run2d):
    _, sim, traj = run2d
    fields = dict(traj.fields)
    index = fields["contact_index"].astype(float)
    index[index < 0] = np.nan  # what xarray makes of an integer variable with a fill value
    fields["contact_index"] = index
    f = da.frames(jd.Trajectory(traj.time, traj.step, fields), sim.state)
    np.testing.assert_array_equal(f.unique, da.frames(traj, sim.state).unique)
