"""What each feature costs per step (settle scene, a = 8, N = 1,024, float64, CPU).

    python experiments/feature_cost.py      # prints a markdown table

Every variant starts from the same state: the settle scene after 5,000 steps
(particles falling and colliding), and runs 2,000 timed steps after a warm-up.
"""

from __future__ import annotations

import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import jaxdem as jd  # noqa: E402
from jaxdem import scenes, simulate  # noqa: E402


def timed(system, sim, n=2000, **kw):
    jd.run(system, sim, n, **kw)  # warm-up: compiles this variant (the same chunk length, so the timed run does not compile)
    t0 = time.perf_counter()
    out, _ = jd.run(system, sim, n, **kw)
    jax.block_until_ready(out.state.position)
    return (time.perf_counter() - t0) / n * 1e3


def main():
    system, state, search = scenes.settle(8)
    sim = jd.init(system, state, search)
    sim = simulate.reallocate(sim, max(0, 16 - sim.neighbours.idx.shape[1]))
    sim, _ = jd.run(system, sim, 5000)
    # the compact tables sized once for the settled pack (4 N pairs, N wall pairs), so no variant overflows while timed
    n = state.count
    sim = simulate.reallocate(sim, 0, max(4 * n - sim.neighbours.pairs.capacity, 0), max(n - sim.neighbours.walls.capacity, 0))
    rows = [("Hertz + Mindlin, walls, gravity (settle)", timed(system, sim))]
    frictionless = system.replace(model=jd.ContactModel(jd.Hertz()))
    rows.append(("frictionless (no tangential law, no rotation)", timed(frictionless, sim.replace(history=jnp.zeros_like(sim.history)))))
    no_walls = sim.replace(state=sim.state.replace(walls=None), wall_history=None, wall_force=None, neighbours=sim.neighbours.replace(walls=None))
    rows.append(("no walls", timed(system, no_walls)))
    no_gravity = system.replace(gravity=None)
    rows.append(("no gravity", timed(no_gravity, sim)))
    energy = system.replace(track_energy=True)
    rows.append(("+ energy bookkeeping", timed(energy, sim.replace(ledger=simulate.Ledger.zero(sim.state.position.dtype)))))
    rows.append(("+ recording positions every 10 steps", timed(system, sim, record_every=10, record=("position",))))
    rows.append(("+ recording contacts every 100 steps", timed(system, sim, record_every=100, record=("contacts",))))
    per_slot = sim.replace(neighbours=sim.neighbours.replace(pairs=None, walls=None))
    rows.append(("per-slot contacts (no pair or wall table)", timed(system, per_slot)))
    base = rows[0][1]
    print("| variant | ms / step | relative |\n|---|---|---|")
    for name, ms in rows:
        print(f"| {name} | {ms:.3f} | {ms / base:.2f} |")


if __name__ == "__main__":
    main()
