"""Angle of repose of a 2D heap against the rolling resistance mu_r (Iwashita-Oda rolling spring).

    python -m experiments.angle_of_repose [--n 300] [--time 0.6]

A column of polydisperse spheres (moving in a plane) is released on a rough
floor and collapses into a heap; the heap's slope is fitted to the free
surface of each flank (between 15 % and 85 % of the heap height). The same
column (seed 0) is run for each mu_r. Results: experiments/results/angle_of_repose.json
and docs/angle_of_repose.png.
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

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
R, E, RHO, MU = 1e-3, 1e7, 2500.0, 0.5
ROLLING = (0.0, 0.05, 0.1, 0.2, 0.4)


def column(n: int, width: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    radius = R * (0.85 + 0.3 * rng.random(n))
    spacing = 2.4 * R
    k = np.arange(n)
    x = np.stack([(k % width) * spacing + spacing / 2, (k // width) * spacing + spacing / 2], 1)
    x += rng.uniform(-0.1, 0.1, x.shape) * R
    return x, radius


def surface_angle(x, r):
    """Mean slope angle (degrees) of the two flanks of the heap's free surface."""
    top = x[:, 1] + r
    height = top.max()
    edges = np.arange(x[:, 0].min() - 2 * R, x[:, 0].max() + 2 * R, 2 * R)
    bins = np.digitize(x[:, 0], edges)
    profile = np.array([[edges[b - 1] + R, top[bins == b].max()] for b in np.unique(bins)])
    crest = profile[np.argmax(profile[:, 1]), 0]
    angles = []
    for side in (profile[:, 0] < crest, profile[:, 0] > crest):
        p = profile[side]
        p = p[(p[:, 1] > 0.15 * height) & (p[:, 1] < 0.85 * height)]
        if len(p) >= 3:
            angles.append(np.degrees(np.arctan(abs(np.polyfit(p[:, 0], p[:, 1], 1)[0]))))
    return float(np.mean(angles)), profile


def heap(mu_r: float, n: int, duration: float):
    x, radius = column(n, width=max(4, int(np.sqrt(n / 2))))
    mats = jd.Materials.create(E, 0.3, RHO, friction=MU, restitution=0.3)
    floor = jd.Planes.create([0.0, 0.0], [0.0, 1.0])
    state = jd.State.create(x, radius, mats, walls=floor)
    rolling = jd.RollingSpring(jnp.asarray(mu_r), damping=jnp.asarray(0.3)) if mu_r > 0 else None
    model = jd.ContactModel(jd.Hertz(), jd.Mindlin(), rolling)
    probe = jd.System(model, mats, jnp.asarray(1.0), jnp.asarray([0.0, -9.81]))
    dt = jd.recommended_step(probe, state, 0.15)
    system = probe.replace(dt=jnp.asarray(dt))
    sim = jd.init(system, state)
    steps = int(duration / dt) // 100 * 100
    sim, _ = jd.run(system, sim, steps, record_every=steps // 10)
    pos, rad = np.asarray(sim.state.position), np.asarray(sim.state.radius)
    angle, profile = surface_angle(pos, rad)
    kinetic = float(0.5 * np.sum(np.asarray(sim.state.mass)[:, None] * np.asarray(sim.state.velocity) ** 2))
    return {"mu_r": mu_r, "angle_deg": angle, "steps": steps, "dt": dt, "final_kinetic_energy": kinetic}, pos, rad, profile


def plot(rows, shapes, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [1, 1.6]})
    axes[0].plot([r["mu_r"] for r in rows], [r["angle_deg"] for r in rows], "o-")
    axes[0].set_xlabel(r"rolling resistance $\mu_r$")
    axes[0].set_ylabel("angle of repose [deg]")
    axes[0].set_title(rf"2D heap, $\mu$ = {MU}, {len(shapes[0][0])} spheres")
    axes[0].grid(alpha=0.3)
    for k, (pos, rad) in enumerate((shapes[0], shapes[-1])):
        colour = "tab:blue" if k == 0 else "tab:red"
        axes[1].add_collection(PatchCollection([Circle(p, r) for p, r in zip(pos, rad)], facecolor=colour, alpha=0.45, edgecolor="none"))
    axes[1].set_aspect("equal")
    axes[1].autoscale_view()
    axes[1].set_title(rf"final heaps: blue $\mu_r$ = {rows[0]['mu_r']}, red $\mu_r$ = {rows[-1]['mu_r']}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=300)
    parser.add_argument("--time", type=float, default=0.6)
    args = parser.parse_args()
    rows, shapes = [], []
    for mu_r in ROLLING:
        t0 = time.time()
        row, pos, rad, _ = heap(mu_r, args.n, args.time)
        row["wall_s"] = time.time() - t0
        print(json.dumps(row), flush=True)
        rows.append(row)
        shapes.append((pos, rad))
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "angle_of_repose.json").write_text(json.dumps({"n": args.n, "time": args.time, "friction": MU, "runs": rows}, indent=1))
    plot(rows, shapes, ROOT / "docs" / "angle_of_repose.png")


if __name__ == "__main__":
    main()
