"""The figure of `evtjax replay --metrics --plot`: per output (dx, dy in mm, dtheta in deg, object
frame), the predicted against the real outcome of the test pushes, and the fitted simulator's
residual against the push angle and against the contact's position along the outline."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from evtjax.errors import EvtjaxError
from evtjax.replay.heldout import FITTED, HeldOut
from evtjax.replay.learned import GP
from evtjax.replay.metrics import OUTPUTS

_SCALE = {"dx": (1e3, "mm"), "dy": (1e3, "mm"), "dtheta": (180 / math.pi, "deg")}


def residual_figure(result: HeldOut):
    """A matplotlib Figure (3 x 3 axes) of the module docstring; the GP's predictions beside the
    fitted simulator's in the scatters where the report has them."""
    from matplotlib.figure import Figure

    test = result.test
    real = test.real()
    angle = np.degrees(test.field("push_angle"))
    position = test.contact_fraction()
    names = test.objects()
    fig = Figure(figsize=(13, 11), layout="constrained")
    axes = fig.subplots(3, 3)
    models = [m for m in (FITTED, GP) if m in result.predictions]
    for row, output in enumerate(OUTPUTS):
        scale, unit = _SCALE[output]
        y = real[:, row] * scale
        scatter = axes[row, 0]
        for model, marker in zip(models, ("o", "x"), strict=False):
            scatter.scatter(
                y, result.predictions[model][:, row] * scale, s=6, marker=marker, label=model
            )
        span = [y.min(), y.max()]
        scatter.plot(span, span, "k-", lw=0.8)
        scatter.set(xlabel=f"real {output} ({unit})", ylabel=f"predicted {output} ({unit})")
        scatter.legend(fontsize=7)
        residual = (result.predictions[FITTED][:, row] - real[:, row]) * scale
        for name in sorted(set(names)):
            rows = names == name
            axes[row, 1].scatter(angle[rows], residual[rows], s=6, label=name)
            axes[row, 2].scatter(position[rows], residual[rows], s=6, label=name)
        axes[row, 1].set(
            xlabel="push angle from the normal (deg)", ylabel=f"{output} residual ({unit})"
        )
        axes[row, 2].set(
            xlabel="contact position (fraction of the perimeter)",
            ylabel=f"{output} residual ({unit})",
        )
        axes[row, 1].axhline(0, color="k", lw=0.8)
        axes[row, 2].axhline(0, color="k", lw=0.8)
        axes[row, 2].legend(fontsize=7)
    report = result.report
    fig.suptitle(f"{len(test)} test pushes (seed {report['seed']}); residual = {FITTED} - real")
    return fig


def save_residual_figure(result: HeldOut, path: Path) -> None:
    """Writes residual_figure to `path` (its suffix picks the format)."""
    try:
        residual_figure(result).savefig(path, dpi=110)
    except (OSError, ValueError) as err:
        raise EvtjaxError(f"{path}: cannot write the figure: {err}") from None
