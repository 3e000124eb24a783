"""The analysis gallery: every plot of jaxdem.plot made from one real simulation.

    python experiments/gallery.py            # simulate (a few minutes on 2 cores), analyse, draw
    python experiments/gallery.py --reuse    # draw again from the cached results file

The test: a 2D strain-controlled biaxial compression at constant volume (no
stress servo exists yet, so every wall moves at a prescribed velocity):

1. N polydisperse disks (spheres moving in the plane, R in [0.7, 1.3] mm) are
   placed at random in a square box at area fraction 0.45, without gravity;
   the walls are smooth (frictionless), as usual for element tests;
2. compaction: the four walls move inwards at constant speed, in segments,
   with a low friction (mu = 0.1) for a dense packing, until the mean wall
   pressure reaches the target; then the walls stop and the packing relaxes;
3. loading: friction set to mu = 0.5; the top wall moves down at a prescribed
   velocity (axial strain rate 1/s, inertial number ~1e-3), the bottom wall
   stays, the lateral walls move out so that the area stays constant (their
   velocity re-set every 1 % of axial strain); positions, velocities, spins,
   contacts and wall forces are recorded 96 times over 8 % axial strain.
   (With fixed lateral walls -- oedometric loading -- the jammed sample only
   compresses elastically: p rose 45-fold with q/p = 0.01 at 8 %, no shearing
   to show.)

The records go to experiments/results/gallery.h5 (a jaxdem results file);
the pictures to docs/gallery/*.png, described in docs/gallery.md. A 3D section
picture comes from the settle scene (432 spheres poured into a box).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np

import jaxdem as jd
import jaxdem.analysis as da
from jaxdem import io, plot

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results" / "gallery.h5"
PICTURES = ROOT / "docs" / "gallery"

N = 600
R_MEAN, SPREAD = 1.0e-3, 0.3
YOUNG, POISSON, DENSITY = 3.0e8, 0.3, 2650.0
TARGET_PRESSURE = 50.0  # N/m: mean wall force per unit wall length (2D, per unit thickness)
STRAIN_RATE, AXIAL_STRAIN, RECORDS = 1.0, 0.08, 96


def random_gas(n, fraction, seed=0):
    """Non-overlapping disks placed at random in a square of the given area fraction."""
    rng = np.random.default_rng(seed)
    r = R_MEAN * (1 + SPREAD * (2 * rng.random(n) - 1))
    side = np.sqrt(np.sum(np.pi * r**2) / fraction)
    x = np.zeros((n, 2))
    for i in range(n):
        for _ in range(100_000):
            p = r[i] + rng.random(2) * (side - 2 * r[i])
            if np.all(np.sum((x[:i] - p) ** 2, 1) > (r[:i] + r[i]) ** 2):
                break
        else:
            raise RuntimeError("random_gas: no room; lower the fraction")
        x[i] = p
    return x, r, side


def materials(friction):
    """Particles (material 0) with the given friction; smooth walls (material 1, frictionless against particles)."""
    table = [[friction, 0.0], [0.0, 0.0]]
    return jd.Materials.create([YOUNG, YOUNG], [POISSON, POISSON], [DENSITY, DENSITY], friction=table, restitution=0.3)


def set_walls(sim, velocity):
    walls = sim.state.walls.replace(velocity=jnp.asarray(velocity, dtype=float))
    return sim.replace(state=sim.state.replace(walls=walls))


def wall_pressure(sim, side):
    """Mean normal force per unit length on the four walls [N/m] (box_walls order: -x, +x, -y, +y)."""
    f = np.abs(np.sum(np.asarray(sim.wall_force) * np.asarray(sim.state.walls.normal), axis=1))
    lengths = np.array([side[1], side[1], side[0], side[0]])
    return float(np.mean(f / lengths))


def box_size(sim):
    p = np.asarray(sim.state.walls.point)
    return np.array([p[1, 0] - p[0, 0], p[3, 1] - p[2, 1]])


def simulate():
    x, r, side = random_gas(N, 0.45)
    mats = materials(0.1)
    walls = jd.box_walls([0.0, 0.0], [side, side], material=1)
    state = jd.State.create(x, r, mats, walls=walls, orientation=True)  # accumulated rotation, for the rotation picture
    model = jd.ContactModel(jd.Hertz(), jd.Mindlin())
    system = jd.System(model, mats, jnp.asarray(1.0))
    dt = 0.5 * jd.stable_step(system, state)
    system = system.replace(dt=jnp.asarray(dt))
    search = jd.NeighbourSearch.for_particles(x, r, box=[side, side])
    sim = jd.init(system, state, search)
    log = {"N": N, "dt": dt}
    t0 = time.perf_counter()
    # 1. isotropic compaction in segments until the wall pressure reaches the target
    speed = 0.05  # m/s per wall
    segment = 2000
    for k in range(200):
        sim = set_walls(sim, [[speed, 0], [-speed, 0], [0, speed], [0, -speed]])
        sim, _ = jd.run(system, sim, segment)
        p = wall_pressure(sim, box_size(sim))
        if p > 0.2 * TARGET_PRESSURE:
            speed = max(0.002, speed * 0.5)
        if p > TARGET_PRESSURE:
            break
    sim = set_walls(sim, np.zeros((4, 2)))
    sim, _ = jd.run(system, sim, 10 * segment)  # relax with the walls fixed
    log.update(compaction_segments=k + 1, pressure_after_relaxing=wall_pressure(sim, box_size(sim)), box=box_size(sim).tolist(),
               compaction_s=time.perf_counter() - t0)
    print("compacted:", json.dumps(log), flush=True)
    # 2. loading: friction 0.5; the top wall moves down at a fixed velocity, the lateral walls move
    #    out so that the area stays constant (velocities re-set every 1 % of axial strain)
    loading = system.replace(materials=materials(0.5))
    height = box_size(sim)[1]
    v = STRAIN_RATE * height
    segments = round(AXIAL_STRAIN / 0.01)
    per_segment = RECORDS // segments
    steps = round(0.01 / STRAIN_RATE / dt / per_segment) * per_segment
    record = ("position", "velocity", "angular_velocity", "orientation", "contacts", "wall_force", "wall_position")
    sim0 = sim
    t1 = time.perf_counter()
    parts = []
    for _ in range(segments):
        w, h = box_size(sim)
        u = 0.5 * w * v / h  # each lateral wall: d(W H)/dt = 2 u H - W v = 0
        sim = set_walls(sim, [[-u, 0], [u, 0], [0, 0], [0, -v]])
        sim, traj = jd.run(loading, sim, steps, record_every=steps // per_segment, record=record)
        parts.append(traj)
    traj = join(parts)
    log.update(loading_steps=steps * segments, loading_s=time.perf_counter() - t1, top_wall_speed=v, initial_height=float(height),
               initial_width=float(box_size(sim0)[0]))
    ds = io.to_dataset(traj, sim.state, attrs={"experiment": "gallery constant-volume biaxial compression", **log})
    # the frame before loading, as the reference of displacements and strains
    ds["reference_position"] = (("particle", "spatial"), np.asarray(sim0.state.position))
    ds["reference_position"].attrs["units"] = "m"
    ds["reference_orientation"] = (("particle", "rotation"), np.asarray(sim0.state.orientation))
    io.write(ds, RESULTS)
    print("loaded:", json.dumps(log), flush=True)


def join(parts):
    """One Trajectory from consecutive runs; per-slot contact arrays padded to the largest K."""
    k = max(p["contact_index"].shape[2] for p in parts)
    fields = {}
    for name in parts[0].fields:
        arrays = []
        for p in parts:
            a = p[name]
            if name.startswith("contact_"):
                pad = [(0, 0), (0, 0), (0, k - a.shape[2])] + [(0, 0)] * (a.ndim - 3)
                a = np.pad(a, pad, constant_values=-1 if name == "contact_index" else 0)
            arrays.append(a)
        fields[name] = np.concatenate(arrays)
    return jd.Trajectory(np.concatenate([p.time for p in parts]), np.concatenate([p.step for p in parts]), fields)


def draw():
    ds = io.open(RESULTS).load()
    f = da.frames(ds)
    ref = ds["reference_position"].values
    last = f.frames - 1
    PICTURES.mkdir(parents=True, exist_ok=True)
    out = {}
    s = da.stress(f)
    b = da.boundary_stress(f)
    bf = da.best_fit_strain(f, reference=ref)
    axial = (ds.attrs["initial_height"] - (f.wall_point[:, 3, 1] - f.wall_point[:, 2, 1])) / ds.attrs["initial_height"]
    lateral = (ds.attrs["initial_width"] - (f.wall_point[:, 1, 0] - f.wall_point[:, 0, 0])) / ds.attrs["initial_width"]
    fab = da.fabric(f)
    strong = da.fabric(f, network="strong")
    ros = da.rose(f)
    co = da.coordination(f)
    dl = da.delaunay_strain(f, reference=ref, particles=~co.rattler.values[0])  # rattlers left out (O'Sullivan §9.5.3)
    po = da.porosity(f, bins=(6, 6))
    disp = f.position[last] - ref
    if "orientation" in ds:  # rotation accumulated since loading began (O'Sullivan Fig. 8.x: rotations in a shear band)
        rotated = ds["orientation"].values[last] - ds["reference_orientation"].values
        out["particles_rotation"] = plot.rotations(f.position[last], f.radius, rotated, path=PICTURES / "particles_rotation.png",
                                                   title="particle rotation since loading began (8 % axial strain)")
    else:  # a results file from before orientations were tracked
        out["particles_rotation"] = plot.particles(f.position[last], f.radius, color=f.angular_velocity[last, :, 0], cmap="coolwarm",
                                                   label="angular velocity [rad/s]", symmetric=True,
                                                   path=PICTURES / "particles_rotation.png", title="particle spin at 8 % axial strain")
    out["particles_displacement"] = plot.particles(f.position[last], f.radius, color=np.linalg.norm(disp, axis=1) * 1e3,
                                                   label="|displacement| [mm]", path=PICTURES / "particles_displacement.png",
                                                   title="displacement magnitude")
    out["displacement_vectors"] = plot.vectors(ref, disp, f.radius, path=PICTURES / "displacement_vectors.png",
                                               title="displacement vectors since loading began", label="|u| [mm]", scale_units=1e3)
    out["velocity_vectors"] = plot.vectors(f.position[last], f.velocity[last], f.radius, path=PICTURES / "velocity_vectors.png",
                                           title="velocity vectors", label="|v| [mm/s]", scale_units=1e3)
    out["force_network"] = plot.force_network(f, last, path=PICTURES / "force_network.png", title="contact force network (strong: f > <f>)")
    out["rose"] = plot.rose(ros.isel(time=[0, last]), path=PICTURES / "rose.png", labels=["start of loading", "8 % axial strain"])
    bc = da.boundary_stress(f, at_contacts=True)
    out["stress_strain"] = plot.stress_strain(axial, {"Love-Weber": s.ratio, "wall forces": b.ratio, "wall contacts": bc.ratio},
                                              volumetric=bf.volumetric, path=PICTURES / "stress_strain.png")
    out["stress_path"] = plot.stress_path(s.p, s.q, path=PICTURES / "stress_path.png", label="Love-Weber", extra={"boundary": (b.p, b.q)})
    out["fabric_evolution"] = plot.fabric_evolution(axial, {"a (all contacts)": fab.a, "a (strong network)": strong.a,
                                                            "a + a_n + a_t": ros.a + ros.a_n + ros.a_t, "2 q/p": 2 * s.ratio},
                                                    coordination={"Z": co.Z, "Z_m": co.Z_mechanical}, path=PICTURES / "fabric_evolution.png")
    out["strain_map"] = plot.strain_map(f.position[last], dl.vertices.values, dl.deviatoric.values[last], path=PICTURES / "strain_map.png",
                                        label="eps_1 - eps_2 [-]", title="Delaunay deviatoric strain since loading began")
    out["porosity_map"] = plot.field_map(po.cell_porosity.isel(time=last), path=PICTURES / "porosity_map.png", label="porosity",
                                         title="local porosity (6 x 6 cells)")
    dist = da.force_distribution(f)
    out["force_distribution"] = plot.force_distribution(dist.isel(time=[0, last]), path=PICTURES / "force_distribution.png",
                                                        labels=["start of loading", "8 % axial strain"])
    summary = {
        "frames": f.frames, "particles": f.count, "axial_strain": float(axial[last]),
        "q_over_p_love_weber": float(s.ratio[last]), "q_over_p_boundary": float(b.ratio[last]),
        "p_love_weber": float(s.p[last]), "p_boundary": float(b.p[last]),
        "a_contacts": float(fab.a[last]), "a_plus_an_plus_at_over_2": float((ros.a + ros.a_n + ros.a_t)[last] / 2),
        "Z": float(co.Z[last]), "Z_mechanical": float(co.Z_mechanical[last]), "rattlers": int(co.rattlers[last]),
        "porosity": float(da.porosity(f).porosity[last]), "volumetric_strain_best_fit": float(bf.volumetric[last]),
        "volume_change_best_fit": float(1 - bf.jacobian[last]),
        "area_change_walls": float(1 - (1 - axial[last]) * (1 - lateral[last])),
    }
    print(json.dumps(summary, indent=1))
    (PICTURES / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return out


def settled_pile():
    """A 3D scene for the section plot: the settle scene (432 spheres poured into a box), 0.3 s of settling."""
    from jaxdem import scenes

    system, state, search = scenes.settle(6)
    sim = jd.init(system, state, search)
    sim, traj = jd.run(system, sim, 30_000, record_every=30_000, record=("position", "contacts"))
    f = da.frames(traj, sim.state)
    ps = da.particle_stress(f).isel(time=-1)
    section = plot.particles(f.position[-1], f.radius, color=ps.p.values, axis=1, label="particle mean stress p [Pa]",
                             path=PICTURES / "section_3d_particle_stress.png",
                             title="3D: section y = mid-width of a settled pile (432 spheres)")
    ros = da.rose_3d(f, azimuth_bins=16, polar_bins=6)
    rose = plot.rose_3d(ros, path=PICTURES / "rose_3d.png", labels=["settled pile"],
                        title="3D contact orientations of the settled pile (gravity along -z)")
    print(json.dumps({"rose_3d_a": float(ros.a.isel(time=-1)), "a_zz": float(ros.anisotropy.isel(time=-1).values[2, 2]),
                      "contacts": int(ros.contacts.isel(time=-1))}))
    return section, rose


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reuse", action="store_true", help="draw from the cached results file")
    args = parser.parse_args(argv)
    if not (args.reuse and RESULTS.exists()):
        simulate()
    draw()
    settled_pile()
    return 0


if __name__ == "__main__":
    sys.exit(main())
