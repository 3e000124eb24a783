"""Pictures of a state (matplotlib, host-side)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def snapshot(position, radius, color=None, path=None, title: str = "", label: str = "speed [m/s]"):
    """Side view (x-z) of the particles as circles, coloured by ``color``; saved to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    x = np.asarray(position)
    r = np.asarray(radius)
    vertical = x.shape[1] - 1
    order = np.argsort(x[:, 1]) if x.shape[1] == 3 else np.arange(len(x))  # far particles drawn first
    fig, ax = plt.subplots(figsize=(5, 6), dpi=120)
    patches = PatchCollection([Circle((x[i, 0], x[i, vertical]), r[i]) for i in order], cmap="viridis", edgecolor="k", linewidth=0.2)
    if color is not None:
        patches.set_array(np.asarray(color)[order])
        fig.colorbar(patches, ax=ax, label=label, shrink=0.8)
    ax.add_collection(patches)
    ax.set_xlim(x[:, 0].min() - 2 * r.max(), x[:, 0].max() + 2 * r.max())
    ax.set_ylim(min(0.0, x[:, vertical].min() - 2 * r.max()), x[:, vertical].max() + 2 * r.max())
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel(("z" if x.shape[1] == 3 else "y") + " [m]")
    ax.set_title(title)
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    plt.close(fig)
    return path
