"""Pictures like the paper's Figures 3–4: tasks, vehicles with 1σ/2σ ellipses, assignment lines.

matplotlib with the non-interactive Agg backend, writing a PNG; nothing here is needed by the
daemon's decision path.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Ellipse

from gcs_alloc.alloc.allocators import IntArray
from gcs_alloc.alloc.problem import Problem

#: Line styles for the assignments drawn, in order.
_STYLES = [("0.45", "--", 1.4), ("tab:red", "-", 2.0), ("tab:green", ":", 2.4), ("tab:purple", "-.", 1.6)]


def _ellipse(mean: np.ndarray, cov: np.ndarray, nsigma: float, **kw: object) -> Ellipse:
    w, v = np.linalg.eigh(cov[:2, :2])
    w = np.clip(w, 0.0, None)
    angle = float(np.degrees(np.arctan2(v[1, 1], v[0, 1])))
    return Ellipse(xy=(float(mean[0]), float(mean[1])), width=2 * nsigma * np.sqrt(w[1]),
                   height=2 * nsigma * np.sqrt(w[0]), angle=angle, **kw)


def draw_scenarios(panels: Sequence[tuple[str, Problem, Mapping[str, IntArray]]], path: Path) -> Path:
    """One panel per (title, problem, {label: assignment}); returns the PNG's path."""
    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 6.0), squeeze=False)
    colours = plt.get_cmap("tab10")
    for ax, (title, prob, assignments) in zip(axes[0], panels):
        for i, vid in enumerate(prob.vehicle_ids):
            mean, cov = prob.vehicle_mean_m[i], prob.vehicle_cov_m2[i]
            col = colours(i % 10)
            for ns, alpha in ((1.0, 0.35), (2.0, 0.12)):
                ax.add_patch(_ellipse(mean, cov, ns, facecolor=col, edgecolor=col, alpha=alpha))
            ax.plot(*mean[:2], "o", color=col, ms=5)
            ax.annotate(vid, mean[:2], textcoords="offset points", xytext=(6, 6), fontsize=9)
        for j, tid in enumerate(prob.task_ids):
            ax.plot(*prob.task_mean_m[j, :2], "x", color="tab:blue", ms=10, mew=2.5)
            ax.annotate(tid, prob.task_mean_m[j, :2], textcoords="offset points",
                        xytext=(6, -12), fontsize=9, color="tab:blue")
        for (label, a), (line_col, ls, lw) in zip(assignments.items(), _STYLES):
            first = True
            for i, j in enumerate(a.tolist()):
                if j < 0:
                    continue
                p, q = prob.vehicle_mean_m[i, :2], prob.task_mean_m[j, :2]
                ax.plot([p[0], q[0]], [p[1], q[1]], color=line_col, ls=ls, lw=lw,
                        label=label if first else None)
                first = False
        ax.set_title(title)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.legend(loc="best", fontsize=8)
    fig.suptitle("Tasks (x), vehicles with 1σ and 2σ ellipses, and assignments", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
