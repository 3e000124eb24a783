"""Peak memory of the settle benchmark: jaxdem (float32, float64) beside LIGGGHTS, same scenes.

    python experiments/memory_benchmark.py 8 16 25          # lattice sizes a (N = 2 a^3)
    python experiments/memory_benchmark.py 8 --steps 1000 --no-peers

Each configuration runs in a fresh process, so its peak resident set size
(``ru_maxrss``) is its own. jaxdem: the settle scene sized as
``settle_benchmark.py`` sized it until 2026-12-21 (16 slots per row, a pair table of 4N, a wall
table of N; it now asks for 3.5 N and 0.35 N), compiled and run for ``--steps`` steps (the peak is reached at
allocation and compilation; the list does not grow afterwards). Reported: the
process's resident set after ``import jax, jaxdem`` (the runtime's baseline),
its peak, the bytes of the simulation state (every leaf of the SimState:
particles, neighbour list and tables, contact history) and XLA's buffer
estimate for the compiled chunk (arguments + outputs + temporaries). LIGGGHTS:
its own peak resident set (GNU ``time -f %M``) for the same initial state and
number of steps, one process (deck and initial state: shared/peers/settle/).

Appends one JSON line per run to experiments/results/memory.jsonl.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
DECKS = HERE.parents[1] / "shared" / "peers" / "settle"


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")  # pragma: no cover - not Linux


def child(a: int, precision: int, steps: int, chunk: int) -> dict:
    """One jaxdem configuration, in this (fresh) process."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import jaxdem as jd
    from jaxdem import scenes, simulate

    baseline = _rss_mb()
    dtype = jnp.float64 if precision == 64 else jnp.float32
    system, state, search = scenes.settle(a, dtype=dtype)
    sim = jd.init(system, state, search)
    n = state.count
    nb = sim.neighbours
    sim = simulate.reallocate(sim, max(16 - nb.idx.shape[1], 0), max(4 * n - nb.pairs.capacity, 0), max(n - nb.walls.capacity, 0))
    state_bytes = sum(np.asarray(x).nbytes for x in jax.tree.leaves(sim))
    compiled = simulate._chunk.lower(system, sim, n_records=1, every=chunk, fields=(), n_run=1).compile()
    m = compiled.memory_analysis()
    xla_bytes = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
    sim, _ = jd.run(system, sim, steps, record_every=chunk, records_per_chunk=1)
    jax.block_until_ready(sim.state.position)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return dict(code="jaxdem", precision=precision, a=a, N=n, steps=steps, baseline_rss_mb=round(baseline, 1), peak_rss_mb=round(peak, 1),
                state_mb=round(state_bytes / 2**20, 2), xla_chunk_mb=round(xla_bytes / 2**20, 2), K=int(sim.neighbours.idx.shape[1]),
                P=sim.neighbours.pairs.capacity, Q=sim.neighbours.walls.capacity)


def liggghts(a: int, steps: int) -> dict:
    """LIGGGHTS's peak resident set on the same initial state (one process)."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = tmp / "settle.data"
        subprocess.run([sys.executable, str(DECKS / "gen_init.py"), str(a), str(data)], check=True, capture_output=True)
        width = repr(a * 2.2e-3)
        cmd = ["/usr/bin/time", "-f", "%M", "-o", str(tmp / "rss.txt"), "liggghts", "-in", str(DECKS / "in.settle.liggghts"),
               "-var", "data", str(data), "-var", "W", width, "-var", "nsteps", str(steps), "-var", "out", "run", "-log", "log.txt"]
        subprocess.run(cmd, cwd=tmp, check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        peak_kb = int((tmp / "rss.txt").read_text().split()[-1])
    n = 2 * a**3
    return dict(code="liggghts", a=a, N=n, steps=steps, peak_rss_mb=round(peak_kb / 1024.0, 1))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sizes", type=int, nargs="*")
    p.add_argument("--precision", type=int, nargs="+", default=[32, 64])
    p.add_argument("--steps", type=int, default=1_000)
    p.add_argument("--chunk", type=int, default=500)
    p.add_argument("--no-peers", action="store_true", help="jaxdem only")
    p.add_argument("--child", nargs=2, type=int, metavar=("A", "PRECISION"), help=argparse.SUPPRESS)
    p.add_argument("--out", default=str(HERE / "results" / "memory.jsonl"))
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child[0], args.child[1], args.steps, args.chunk)))
        return 0
    stamp = dict(date=datetime.date.today().isoformat(), machine=platform.processor() or platform.machine(), cores=os.cpu_count())
    rows = []
    for a in args.sizes:
        for precision in args.precision:
            out = subprocess.run([sys.executable, __file__, "--child", str(a), str(precision), "--steps", str(args.steps),
                                  "--chunk", str(args.chunk)], check=True, capture_output=True, text=True).stdout
            rows.append({**json.loads(out.strip().splitlines()[-1]), **stamp})
        if not args.no_peers:
            rows.append({**liggghts(a, args.steps), **stamp})
    with open(args.out, "a") as f:
        for row in rows:
            print(json.dumps(row), flush=True)
            f.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
