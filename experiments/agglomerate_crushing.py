"""Crushing a bonded agglomerate between two platens (O'Sullivan 2011 §4.3).

    python -m experiments.agglomerate_crushing [--radius 4] [--speed 0.1]

An FCC agglomerate of equal spheres (agglomerate radius in particle radii),
every touching pair joined by a Potyondy-Cundall parallel bond, sits on a
fixed floor; a rigid platen comes down at constant speed until the
agglomerate has been compressed by 25 % of its height. The platen force
and the number of broken bonds are recorded against the platen displacement.
Results: experiments/results/agglomerate_crushing.json and docs/agglomerate_crushing.png.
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

import jaxdem as jd
from jaxdem import bonds as jb

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
R, E, RHO = 1e-3, 1e8, 2500.0
BOND = {"normal_stiffness": 5e10, "shear_stiffness": 2e10, "tensile_strength": 2e6, "shear_strength": 2e6, "radius_ratio": 0.5}


def crush(radius_in_particles: float, speed: float, strain: float = 0.25):
    x = jb.agglomerate(radius_in_particles * R, R, 3)
    x[:, 2] -= x[:, 2].min() - R  # resting on the floor z = 0
    pairs = jb.bond_pairs(x, R, gap=1e-3)
    top = float(x[:, 2].max() + R)
    mats = jd.Materials.create(E, 0.3, RHO, friction=0.5, restitution=0.5)
    walls = jd.Planes.create([[0.0, 0.0, 0.0], [0.0, 0.0, top]], [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], velocity=[[0.0, 0.0, 0.0], [0.0, 0.0, -speed]])
    state = jd.State.create(x, R, mats, walls=walls)
    law = jb.ParallelBond(**{k: jnp.asarray(v) for k, v in BOND.items()})
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(1.0), damping=jd.LocalDamping(jnp.asarray(0.3)), bonds=law)
    k_bond = BOND["normal_stiffness"] * np.pi * (BOND["radius_ratio"] * R) ** 2
    mass = 4 / 3 * np.pi * RHO * R**3
    dt = min(0.1 * 2 * np.sqrt(mass / k_bond), jd.recommended_step(system.replace(bonds=None), state, 0.2))
    system = system.replace(dt=jnp.asarray(dt))
    sim = jd.init(system, state, bonds=jb.BondState.create(pairs, 3))
    travel = strain * (top - 0.0)
    records = 80
    every = max(1, int(travel / speed / dt / records))
    broken = []
    _, traj = jd.run(system, sim, every * records, record_every=every, record=["wall_force", "wall_position"], records_per_chunk=1,
                     callback=lambda chunk, s: broken.append(int(s.bonds.broken)))
    disp = top - traj["wall_position"][:, 1, 2]
    force = traj["wall_force"][:, 1, 2]
    return {"particles": len(x), "bonds": len(pairs), "dt": dt, "steps": every * records, "displacement": disp.tolist(),
            "platen_force": force.tolist(), "broken": broken, "diameter": top}


def plot(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.asarray(res["displacement"]) / res["diameter"]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.plot(d, res["platen_force"], "k-")
    ax.set_xlabel("platen displacement / agglomerate height")
    ax.set_ylabel("platen force [N]")
    ax2 = ax.twinx()
    ax2.plot(d, np.asarray(res["broken"]) / res["bonds"], "r--")
    ax2.set_ylabel("fraction of bonds broken", color="r")
    ax.set_title(f"crushing a bonded agglomerate ({res['particles']} spheres, {res['bonds']} parallel bonds)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--radius", type=float, default=6.0)
    parser.add_argument("--speed", type=float, default=0.1)
    args = parser.parse_args()
    t0 = time.time()
    res = crush(args.radius, args.speed)
    res["wall_s"] = time.time() - t0
    print(json.dumps({k: v for k, v in res.items() if not isinstance(v, list)}), "peak force", max(res["platen_force"]), "broken", res["broken"][-1])
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "agglomerate_crushing.json").write_text(json.dumps(res))
    plot(res, ROOT / "docs" / "agglomerate_crushing.png")


if __name__ == "__main__":
    main()
