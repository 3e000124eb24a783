"""What each feature costs per step (settle scene, a = 8, N = 1,024, float64, CPU).

    python experiments/feature_cost.py      # prints a markdown table

Every variant starts from the same state: the settle scene after 5,000 steps
(particles falling and colliding), and runs 2,000 timed steps after a warm-up,
three times in rotation with the other variants; the table gives the fastest
of the three (at 1k a step is ~100 small kernels and single runs vary by
~20 % on a shared machine).
"""

from __future__ import annotations

import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import jaxdem as jd  # noqa: E402
from jaxdem import scenes, simulate  # noqa: E402


def timed(variants, n=2000, rounds=3):
    """ms per step of each (name, system, sim, run kwargs): the fastest of ``rounds`` runs, taken in rotation."""
    for _, system, sim, kw in variants:
        jd.run(system, sim, n, **kw)  # warm-up: compiles this variant (the same chunk length, so the timed runs do not compile)
    best = [float("inf")] * len(variants)
    for _ in range(rounds):
        for k, (_, system, sim, kw) in enumerate(variants):
            t0 = time.perf_counter()
            out, _ = jd.run(system, sim, n, **kw)
            jax.block_until_ready(out.state.position)
            best[k] = min(best[k], (time.perf_counter() - t0) / n * 1e3)
    return [(name, ms) for (name, *_), ms in zip(variants, best)]


def main():
    system, state, search = scenes.settle(8)
    sim = jd.init(system, state, search)
    sim = simulate.reallocate(sim, max(0, 16 - sim.neighbours.idx.shape[1]))
    sim, _ = jd.run(system, sim, 5000)
    # the compact tables sized once for the settled pack (4 N pairs, N wall pairs), so no variant overflows while timed
    n = state.count
    sim = simulate.reallocate(sim, 0, max(4 * n - sim.neighbours.pairs.capacity, 0), max(n - sim.neighbours.walls.capacity, 0))
    frictionless = system.replace(model=jd.ContactModel(jd.Hertz()))
    no_walls = sim.replace(state=sim.state.replace(walls=None), wall_history=None, wall_force=None, neighbours=sim.neighbours.replace(walls=None))
    energy = system.replace(track_energy=True)
    per_slot = sim.replace(neighbours=sim.neighbours.replace(pairs=None, walls=None))
    rows = timed([
        ("Hertz + Mindlin, walls, gravity (settle)", system, sim, {}),
        ("frictionless (no tangential law, no rotation)", frictionless, sim.replace(history=jnp.zeros_like(sim.history)), {}),
        ("no walls", system, no_walls, {}),
        ("no gravity", system.replace(gravity=None), sim, {}),
        ("+ energy bookkeeping", energy, sim.replace(ledger=simulate.Ledger.zero(sim.state.position.dtype)), {}),
        ("+ recording positions every 10 steps", system, sim, dict(record_every=10, record=("position",))),
        ("+ recording contacts every 100 steps", system, sim, dict(record_every=100, record=("contacts",))),
        ("per-slot contacts (no pair or wall table)", system, per_slot, {}),
    ])
    base = rows[0][1]
    print("| variant | ms / step | relative |\n|---|---|---|")
    for name, ms in rows:
        print(f"| {name} | {ms:.3f} | {ms / base:.2f} |")


if __name__ == "__main__":
    main()
