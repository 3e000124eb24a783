"""The whole benchmark suite in one command, one run after the other on this machine (issue 8 item 1).

    python experiments/benchmarks.py                  # N = 1k, 8k, 31k; ~45 min on 2 cores
    python experiments/benchmarks.py --sizes 8 16     # smaller
    python experiments/benchmarks.py --dry-run        # print the commands only

In order: the settle scene in LIGGGHTS (``peers.py``, needs ``apt-get install
liggghts``) and in jaxdem, float32 and float64 (``settle_benchmark.py``); the
batch of 64 scenes against 64 sequential LIGGGHTS runs (``batch_benchmark.py``);
the cost of each feature (``feature_cost.py``); peak memory beside LIGGGHTS
(``memory_benchmark.py``); then the settle table of docs/performance.md is
rewritten from the results (``performance_report.py``). Every script appends
its rows, with the date and the machine, to experiments/results/*.jsonl, so
the figures of one invocation are comparable; each runs in a process of its
own, so no compiled code or memory is carried from one to the next.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def commands(sizes: list[int]) -> list[list[str]]:
    py, s = sys.executable, [str(a) for a in sizes]
    return [
        [py, str(HERE / "peers.py"), *s],
        [py, str(HERE / "settle_benchmark.py"), *s],
        [py, str(HERE / "batch_benchmark.py"), "--precision", "64", "32"],
        [py, str(HERE / "feature_cost.py")],
        [py, str(HERE / "memory_benchmark.py"), *s],
        [py, str(HERE / "performance_report.py")],
    ]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[8, 16, 25], help="settle lattice sizes a (N = 2 a^3)")
    p.add_argument("--dry-run", action="store_true", help="print the commands and stop")
    args = p.parse_args(argv)
    for cmd in commands(args.sizes):
        print("$", shlex.join(cmd), flush=True)
        if args.dry_run:
            continue
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
