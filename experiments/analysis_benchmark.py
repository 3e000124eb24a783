"""Benchmark of jaxdem.analysis: every measure on a real trajectory of ~10,000 spheres x 100 frames.

    python experiments/analysis_benchmark.py            # writes docs/performance_analysis.md

The trajectory is simulated first (not timed): a face-centred cubic packing of
N = 4 x 14 x 14 x 13 = 10,192 spheres (R = 1 mm +- 1 %) in a box whose top
wall moves down, every sphere touching its 12 neighbours (Hertz-Mindlin);
200 steps recorded every 2 (positions, velocities, spins, contacts, wall
forces and positions). Then each measure runs on all 100 frames, timed with
``time.perf_counter`` (best of ``--repeat``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np

import jaxdem as jd
import jaxdem.analysis as da
from _machine import cpu_model

ROOT = Path(__file__).resolve().parents[1]
R = 1.0e-3


def fcc_packing(cells=(14, 14, 13), seed=0):
    rng = np.random.default_rng(seed)
    a = 2 * R * 0.998 * np.sqrt(2)  # nearest neighbours a / sqrt(2) apart, 0.2 % closer than touching
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    grid = np.stack(np.meshgrid(*[np.arange(c) for c in cells], indexing="ij"), -1).reshape(-1, 1, 3)
    x = (grid + basis[None]).reshape(-1, 3) * a + 0.999 * R  # walls 0.999 R from the outer centres
    r = R * (1 + 0.01 * (2 * rng.random(len(x)) - 1))
    return x, r, x.max(axis=0) + 0.999 * R


def trajectory(frames=100, every=2):
    x, r, box = fcc_packing()
    mats = jd.Materials.create(7e7, 0.3, 2650.0, friction=0.5, restitution=0.5)
    walls = jd.box_walls(np.zeros(3), box)
    walls = walls.replace(velocity=walls.velocity.at[5].set([0.0, 0.0, -0.05]))
    state = jd.State.create(x, r, mats, walls=walls)
    system = jd.System(jd.ContactModel(jd.Hertz(), jd.Mindlin()), mats, jnp.asarray(1.0))
    system = system.replace(dt=jnp.asarray(0.5 * jd.stable_step(system, state)))
    sim = jd.init(system, state, jd.NeighbourSearch.for_particles(x, r, box=box))
    record = ("position", "velocity", "angular_velocity", "contacts", "wall_force", "wall_position")
    t0 = time.perf_counter()
    sim, traj = jd.run(system, sim, frames * every, record_every=every, record=record, records_per_chunk=10, progress=True)
    return sim, traj, time.perf_counter() - t0


def timed(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--out", default=str(ROOT / "docs" / "performance_analysis.md"))
    args = parser.parse_args(argv)
    sim, traj, sim_s = trajectory()
    n, k = traj["contact_index"].shape[1:]
    print(f"simulated N = {n}, K = {k}, {len(traj.time)} frames in {sim_s:.1f} s", flush=True)
    measures = {
        "frames(traj, state) + contact geometry": lambda: _geometry(da.frames(traj, sim.state)),
    }
    f = da.frames(traj, sim.state)
    _geometry(f)
    ref = f.position[0]
    measures.update({
        "stress (Love-Weber, whole sample)": lambda: da.stress(f),
        "particle_stress": lambda: da.particle_stress(f),
        "boundary_stress": lambda: da.boundary_stress(f),
        "fabric (Satake, branch, force-weighted)": lambda: da.fabric(f),
        "fabric, strong network": lambda: da.fabric(f, network="strong"),
        "coordination + rattlers": lambda: da.coordination(f),
        "force_distribution": lambda: da.force_distribution(f),
        "strong_weak": lambda: da.strong_weak(f),
        "contact_graph (csgraph, per frame)": lambda: da.contact_graph(f),
        "porosity (wall box)": lambda: da.porosity(f),
        "porosity (4 x 4 x 4 cells, clipped)": lambda: da.porosity(f, bins=4),
        "best_fit_strain": lambda: da.best_fit_strain(f, reference=ref),
        "delaunay_strain (tetrahedra + per particle)": lambda: da.delaunay_strain(f, reference=ref),
    })
    rows = []
    for name, fn in measures.items():
        seconds, _ = timed(fn, args.repeat)
        rows.append((name, seconds))
        print(f"{seconds:8.2f} s  {name}", flush=True)
    total = sum(s for _, s in rows)
    z = float(da.coordination(f).Z[-1])
    machine = f"{cpu_model()}, {_cpu_count()} cores ({platform.system()}), Python {platform.python_version()}, NumPy {np.__version__}"
    lines = [
        "# Analysis performance",
        "",
        (f"`python experiments/analysis_benchmark.py` (float64, best of {args.repeat}). Trajectory: a real jaxdem run, "
         f"N = {n} spheres, {len(traj.time)} frames, K = {k} neighbour slots per particle, Z = {z:.2f} at the last frame "
         "(FCC packing compressed by the top wall; simulation time not included)."),
        "",
        f"- date: {datetime.date.today().isoformat()}",
        f"- machine: {machine}; CPU only; load average {_load():.1f} when finished (other jobs share the machine: upper bounds)",
        "",
        "| measure (all 100 frames) | seconds |",
        "|---|---:|",
        *[f"| {name} | {s:.2f} |" for name, s in rows],
        f"| **all of the above** | **{total:.1f}** |",
        "",
        "Every measure is vectorised over frames and contacts with NumPy (the per-slot (T, N, K)",
        "layout of the runner, masked); only `contact_graph` loops over frames (one sparse graph",
        "each) and the rattler search repeats until no particle changes.",
        "",
    ]
    Path(args.out).write_text("\n".join(lines))
    (ROOT / "experiments" / "results").mkdir(exist_ok=True)
    with open(ROOT / "experiments" / "results" / "analysis_benchmark.jsonl", "a") as fh:
        fh.write(json.dumps({"date": datetime.datetime.now().isoformat(timespec="seconds"), "N": int(n), "frames": len(traj.time),
                             "K": int(k), "machine": machine, "seconds": dict(rows)}) + "\n")
    print(f"total {total:.1f} s; wrote {args.out}")


def _geometry(f):
    return f.branch, f.normal, f.arm, f.unique, f.normal_force


def _load():
    import os

    return os.getloadavg()[0]


def _cpu_count():
    import os

    return os.cpu_count()


if __name__ == "__main__":
    main()
