"""Figures and Markdown reports. Everything drawn is in the object frame O, in millimetres."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # reports are written to files, never shown
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from evtjax.objects import ObjectSpec  # noqa: E402

CONFIG_COLOURS = {"A": "tab:green", "B": "tab:orange", "C": "tab:purple"}


def draw_outline(ax, spec: ObjectSpec, edge_ids: bool = False) -> None:
    """The outline (straight edges black, curved blue), its hull dashed, the origin of O."""
    outline = spec.outline * 1e3
    closed = np.vstack([outline, outline[:1]])
    hull = np.vstack([spec.hull, spec.hull[:1]]) * 1e3
    ax.plot(hull[:, 0], hull[:, 1], "--", color="0.6", lw=1, label="convex hull")
    straight = spec.segment_straight
    for v in range(len(outline)):
        colour = "black" if straight[v] else "tab:blue"
        ax.plot(closed[v : v + 2, 0], closed[v : v + 2, 1], color=colour, lw=1.6)
    ax.plot(0, 0, "k+", ms=10, label="origin of O (area centroid)")
    if edge_ids:
        for edge in spec.edges:
            members = np.flatnonzero(spec.segment_edge == edge.id)
            mid = members[len(members) // 2]
            a, b = closed[mid], closed[mid + 1]
            point = (a + b) / 2 if len(members) % 2 == 1 or len(members) == 1 else a
            tangent = (b - a) / max(np.linalg.norm(b - a), 1e-9)
            outward = np.array([tangent[1], -tangent[0]])
            x, y = point + 6 * outward
            ax.text(x, y, str(edge.id), ha="center", va="center", fontsize=8,
                    color="black" if edge.straight else "tab:blue")
    ax.set_aspect("equal")
    ax.margins(0.08)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")


def plot_object(spec: ObjectSpec, path: Path) -> None:
    """One object: outline, hull, edge ids, lead-block cells, configurations and their CoMs."""
    fig, ax = plt.subplots(figsize=(6, 5.5))
    draw_outline(ax, spec, edge_ids=True)
    half = spec.block_size[:2] * 1e3 / 2
    for i, (x, y) in enumerate(spec.cells * 1e3):
        ax.add_patch(plt.Rectangle((x - half[0], y - half[1]), 2 * half[0], 2 * half[1],
                                   fill=False, ec="0.75", lw=0.8))
        ax.text(x, y - half[1] + 2, str(i), ha="center", fontsize=6, color="0.5")
    for name, cells in sorted(spec.configs.items()):
        colour = CONFIG_COLOURS.get(name, "tab:red")
        xy = spec.cells[list(cells)] * 1e3
        ax.plot(xy[:, 0], xy[:, 1], "s", ms=7, mfc="none", mec=colour, mew=1.6)
        com = spec.mass_properties(name).com_xy * 1e3
        ax.plot(*com, "o", color=colour, ms=7,
                label=f"config {name}: CoM ({com[0]:.1f}, {com[1]:.1f}) mm")
    ax.set_title(f"{spec.name} ({spec.category.replace('_', ' ')}), edge ids; curved in blue")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0, -0.12), ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
