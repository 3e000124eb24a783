"""Two-sphere clumps settling in a box beside spheres: packing fraction and a picture.

    python experiments/clumps.py [--bodies 150]

Two runs with the same grains (R = 1 mm members, E = 10 MPa, mu = 0.5, e = 0.3,
Cundall local damping 0.3 to reach rest): ``bodies`` single spheres, and
``bodies`` rigid two-sphere clumps (member spacing 1.2 R, lens-corrected
inertia), each poured from a loose lattice into the same open box under
gravity. The packing fraction is measured by Monte-Carlo points in a slab
of the bed away from the floor and the free surface (union of the spheres,
so clump overlaps are counted once). Results: experiments/results/clumps.json
and docs/clumps.png.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

import jaxdem as jd
from jaxdem import clump, plot

ROOT = Path(__file__).resolve().parents[1]
R = 1e-3
SPACING = 1.2 * R  # clump member centre distance
WIDTH = 10 * R


def scene(bodies: int, clumps: bool, seed: int = 0):
    mats = jd.Materials.create(1e7, 0.3, 2500.0, friction=0.5, restitution=0.3)
    per_layer = int(WIDTH // (3.5 * R)) ** 2
    layers = -(-bodies // per_layer)
    side = int(WIDTH // (3.5 * R))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side), np.arange(layers), indexing="ij"), -1).reshape(-1, 3)[:bodies]
    centres = (grid + 0.5) * 3.5 * R + np.array([0.0, 0.0, R])
    rng = np.random.default_rng(seed)
    walls = jd.box_walls([0, 0, 0], [side * 3.5 * R, side * 3.5 * R, 0], open_top=True)
    velocity = rng.uniform(-0.05, 0.05, (bodies, 3))
    if clumps:
        x, r, body = clump.place([[-0.5 * SPACING, 0, 0], [0.5 * SPACING, 0, 0]], [R, R], centres, key=jax.random.key(seed))
        state = jd.State.create(x, r, mats, walls=walls, velocity=np.repeat(velocity, 2, axis=0))
        state = clump.attach(state, mats, body)
    else:
        state = jd.State.create(centres, R, mats, walls=walls, velocity=velocity)
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(1.0), jnp.asarray([0.0, 0.0, -9.81]),
                       damping=jd.LocalDamping(jnp.asarray(0.3)))
    system = system.replace(dt=jnp.asarray(0.63 * jd.stable_step(system, state)))  # 0.3 of the normal limit: the results
    search = jd.NeighbourSearch.for_particles(state.position, state.radius, box=[side * 3.5 * R, side * 3.5 * R, (layers + 1) * 3.5 * R])
    return system, state, search, side * 3.5 * R


def packing_fraction(x, r, width, points=400_000, seed=1) -> tuple[float, float, float]:
    """Solid fraction of the union of spheres in the slab [2 R, top - 2 R] (Monte Carlo; returns value, 1-sigma, top)."""
    top = float(np.quantile(x[:, 2] + r, 0.95))
    lo, hi = 2 * R, top - 2 * R
    rng = np.random.default_rng(seed)
    p = rng.uniform([R, R, lo], [width - R, width - R, hi], (points, 3))
    d, _ = cKDTree(x).query(p)
    phi = float(np.mean(d <= r.max()))
    return phi, float(np.sqrt(phi * (1 - phi) / points)), top


def settle(bodies: int, clumps: bool, steps: int):
    system, state, search, width = scene(bodies, clumps)
    sim = jd.init(system, state, search)
    t0 = time.perf_counter()
    sim, traj = jd.run(system, sim, steps, record_every=steps // 10, record=("energy",))
    wall = time.perf_counter() - t0
    ke = traj["energy_kinetic_translational"] + traj["energy_kinetic_rotational"]
    x, r = np.asarray(sim.state.position), np.asarray(sim.state.radius)
    phi, err, top = packing_fraction(x, r, width)
    return sim, {"clumps": clumps, "bodies": bodies, "particles": int(state.count), "steps": steps, "dt": float(system.dt),
                 "wall_s": wall, "kinetic_energy_end": float(ke[-1]), "kinetic_energy_max": float(ke.max()),
                 "packing_fraction": phi, "packing_fraction_sigma": err, "bed_top_m": top}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--bodies", type=int, default=150)
    parser.add_argument("--steps", type=int, default=60_000)
    args = parser.parse_args()
    out, sims = [], {}
    for clumps in (False, True):
        sim, summary = settle(args.bodies, clumps, args.steps)
        print(json.dumps(summary), flush=True)
        out.append(summary)
        sims[clumps] = sim
    (ROOT / "experiments" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "experiments" / "results" / "clumps.json").write_text(json.dumps(out, indent=1) + "\n")
    plt = plot._pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5), dpi=120)
    for ax, (clumps, sim), s in zip(axes, sims.items(), out):
        x, r = np.asarray(sim.state.position), np.asarray(sim.state.radius)
        colour = np.asarray(sim.state.clumps.body) % 7 if clumps else np.zeros(len(r))
        plot.particles(x, r, color=colour, ax=ax, cmap="tab10", axis=1, at=float(np.median(x[:, 1])),
                       title=f"{'two-sphere clumps' if clumps else 'spheres'}: phi = {s['packing_fraction']:.3f}")
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "clumps.png")


if __name__ == "__main__":
    main()
