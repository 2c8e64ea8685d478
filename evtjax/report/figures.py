"""Figures, in the object frame O and in millimetres: the command-line figures (`evtjax objects
--plot`, `estimate --plot`, `translate --plot`, `train pushnet`) and how every figure of a report
is written (the formats a study asks for, named by their suffix)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from evtjax import region as region_ops
from evtjax.errors import EvtjaxError
from evtjax.objects import ObjectSpec
from evtjax.zmtep.planner import TranslateConfig

CONFIG_COLOURS = {"A": "tab:green", "B": "tab:orange", "C": "tab:purple"}

# Resolution of the PNG figures (svg and pdf are vector; --plot picks the format by suffix).
PNG_DPI = 150


def savefig(fig, path: Path, dpi: int = PNG_DPI) -> None:
    """fig written to path, in the format its suffix names (.png, .svg, .pdf); a full disk or an
    unwritable folder is refused naming the file."""
    try:
        fig.savefig(path, dpi=dpi)
    except OSError as err:
        plt.close(fig)
        raise EvtjaxError(f"{path}: cannot write the figure ({err.strerror or err})") from None


@dataclasses.dataclass(frozen=True)
class FigureDir:
    """Where a report's figures go (its directory) and in which formats (the study's [report]
    format; the first is the one the Markdown links)."""

    path: Path
    formats: tuple[str, ...] = ("png",)

    def save(self, fig, stem: str) -> str:
        """fig written as path/stem.<format> for each format and closed; the linked file's name."""
        for suffix in self.formats:
            savefig(fig, self.path / f"{stem}.{suffix}")
        plt.close(fig)
        return f"{stem}.{self.formats[0]}"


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
            ax.text(
                x,
                y,
                str(edge.id),
                ha="center",
                va="center",
                fontsize=8,
                color="black" if edge.straight else "tab:blue",
            )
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
        ax.add_patch(
            plt.Rectangle(
                (x - half[0], y - half[1]), 2 * half[0], 2 * half[1], fill=False, ec="0.75", lw=0.8
            )
        )
        ax.text(x, y - half[1] + 2, str(i), ha="center", fontsize=6, color="0.5")
    for name, cells in sorted(spec.configs.items()):
        colour = CONFIG_COLOURS.get(name, "tab:red")
        xy = spec.cells[list(cells)] * 1e3
        ax.plot(xy[:, 0], xy[:, 1], "s", ms=7, mfc="none", mec=colour, mew=1.6)
        com = spec.mass_properties(name).com_xy * 1e3
        ax.plot(
            *com,
            "o",
            color=colour,
            ms=7,
            label=f"config {name}: CoM ({com[0]:.1f}, {com[1]:.1f}) mm",
        )
    ax.set_title(f"{spec.name} ({spec.category.replace('_', ' ')}), edge ids; curved in blue")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0, -0.12), ncol=2)
    fig.tight_layout()
    savefig(fig, path)
    plt.close(fig)


def plot_estimate(result, path: Path) -> None:
    """`draw_estimate` as a figure file (.png, .svg or .pdf by the suffix)."""
    fig, ax = plt.subplots(figsize=(6, 5.5))
    draw_estimate(ax, result)
    fig.tight_layout()
    savefig(fig, path)
    plt.close(fig)


def draw_estimate(ax, result) -> None:
    """Like the paper's Fig. 9, on `ax` (mm in O): the object, the CoM region after each push
    (darker = later), the pushes (commanded, arrows) and the true and estimated CoM. A method
    that keeps no region (qp-uniform, pushnet: result.record is None) is drawn with its pushes
    and points only. result: a pipeline.SingleEstimate."""
    spec, grid, record = result.spec, result.grid, result.record
    draw_outline(ax, spec)
    shades = plt.cm.Greens(np.linspace(0.25, 0.9, len(result.regions)))
    for shade, a_com in zip(shades, result.regions, strict=True):
        geometry = region_ops.to_polygon(grid, a_com)
        for piece in getattr(geometry, "geoms", [geometry]):
            if not piece.is_empty:
                xy = np.asarray(piece.exterior.coords) * 1e3
                ax.fill(xy[:, 0], xy[:, 1], color=shade, alpha=0.45, lw=0)
    if record is None:  # the QP's or the network's pushes, every one of them made
        record = result.qp
        pushes = np.arange(record.contact.shape[1])
    else:
        pushes = np.flatnonzero(record.pushed[0])
    for t in pushes:
        p = record.contact[0, t] * 1e3
        d = record.direction[0, t] * 12
        ax.annotate(
            "", xy=p + d, xytext=p - d, arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.4)
        )
        ax.text(*(p - 1.6 * d), str(t + 1), color="tab:red", fontsize=8, ha="center", va="center")
    ax.plot(*(result.com * 1e3), "o", color="tab:green", mec="k", ms=8, label="true CoM")
    summary = result.summary()
    ax.plot(
        *summary["estimate_mm"],
        "o",
        color="tab:red",
        mec="k",
        ms=6,
        label=f"estimate (error {summary['error_mm']:.1f} mm)",
    )
    ax.set_title(f"{spec.name}: {result.method}, {summary['n_pushes']} pushes")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0, -0.12), ncol=2)


def plot_translation(spec: ObjectSpec, stable, plan, path: Path, max_directions: int = 12) -> None:
    """`draw_translation` as a figure file (.png, .svg or .pdf by the suffix)."""
    fig, ax = plt.subplots(figsize=(6, 5.5))
    draw_translation(ax, spec, stable, plan, max_directions)
    fig.tight_layout()
    savefig(fig, path)
    plt.close(fig)


def draw_translation(ax, spec: ObjectSpec, stable, plan, max_directions: int = 12) -> None:
    """Like Fig. 16, on `ax` (mm in O): the object, the CoM region, up to `max_directions`
    stable directions (at the region's centroid) with their configurations' contacts in the
    same colour, and the plan (black arrows, numbered) towards the target (dashed)."""
    draw_outline(ax, spec)
    region = np.vstack([stable.region.vertices, stable.region.vertices[:1]]) * 1e3
    ax.fill(region[:, 0], region[:, 1], color="tab:green", alpha=0.4, lw=0, label="CoM region")
    groups = stable.directions(TranslateConfig().direction_bin)
    show = [
        groups[i] for i in np.unique(np.linspace(0, len(groups) - 1, max_directions).astype(int))
    ]
    colours = plt.cm.hsv(np.linspace(0, 1, len(show), endpoint=False))
    c = stable.region.centroid * 1e3
    for colour, members in zip(colours, show, strict=True):
        k = members[0]
        p = stable.configs["contacts"][k] * 1e3
        d = stable.configs["direction"][k]
        ax.plot(p[:, 0], p[:, 1], "o", color=colour, ms=5, mec="k", mew=0.4)
        ax.annotate("", xy=c + 25 * d, xytext=c, arrowprops=dict(arrowstyle="->", color=colour))
    origin = np.zeros(2)
    for i, push in enumerate(plan.pushes, 1):
        step = push.direction * push.distance * 1e3
        ax.annotate(
            "", xy=origin + step, xytext=origin, arrowprops=dict(arrowstyle="->", color="k", lw=1.6)
        )
        ax.text(*(origin + step / 2), str(i), fontsize=9, ha="right", va="bottom")
        origin = origin + step
    t = plan.target * 1e3
    ax.plot([0, t[0]], [0, t[1]], "k--", lw=1, label="target")
    ax.set_title(
        f"{spec.name}: {len(stable)} configurations, {len(groups)} directions, "
        f"spans R^2: {stable.spans_plane}"
    )
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0, -0.12), ncol=2)


def plot_training_curve(curve: dict, path: Path) -> None:
    """`evtjax train pushnet`'s figure: the training loss (mean error / R over the pushes) and
    the held-out error after the last push (mm) against the Adam step."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(curve["step"], curve["train_loss"], label="train loss (error / R)")
    ax.set_xlabel("step")
    ax.set_ylabel("train loss (error / R)")
    twin = ax.twinx()
    twin.plot(curve["check_step"], curve["check_error_mm"], "o-", color="C1", label="held-out")
    twin.set_ylabel("held-out error after the last push (mm)", color="C1")
    fig.legend(loc="upper right")
    fig.tight_layout()
    savefig(fig, path)
    plt.close(fig)
