"""Reports open with their guarantees, and every figure says what it draws: the figures of a
report built from a tiny study run (the ideal-MVT engine, so no physics), read back as
matplotlib objects, have labelled axes and a legend; the translation figures carry their goal
and condition lines; --plot writes the format its suffix names."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import evtjax.report as report
from evtjax.cli import main
from evtjax.errors import EvtjaxError
from evtjax.report import figures as report_figures

SUITE = """\
# Two parts on the ideal MVT engine: a report of each experiment that needs no physics.
name = "figures"
objects = ["rectangle"]
trials = 6
chunk_size = 6
seed = 3

[[parts]]
name = "votes"
experiment = "single_push"
[parts.physics]
engine = "mvt"
[parts.assumed]
delta_deg = {uniform = [0.0, 8.0]}

[[parts]]
name = "estimates"
experiment = "com_estimation"
[parts.physics]
engine = "mvt"
[parts.normals]
source = "exact"
[parts.algorithm]
pushes = 2
grid = 64
"""


@pytest.fixture
def saved(monkeypatch):
    """Every figure a report saves, by file name, kept after it is written and closed."""
    figures: dict[str, object] = {}
    original = report_figures.savefig

    def keep(fig, path, dpi=report.PNG_DPI):
        figures[Path(path).name] = fig
        original(fig, path, dpi)

    monkeypatch.setattr(report_figures, "savefig", keep)
    return figures


def assert_described(name: str, fig) -> None:
    """Every drawn axes has both labels; the figure has a legend with entries."""
    drawn = [ax for ax in fig.axes if ax.axison]
    assert drawn, name
    for ax in drawn:
        assert ax.get_xlabel().strip() and ax.get_ylabel().strip(), name
    legends = [ax.get_legend() for ax in drawn if ax.get_legend()] + list(fig.legends)
    assert legends, f"{name}: no legend"
    assert all(t.get_text().strip() for lg in legends for t in lg.get_texts()), name
    assert "_" not in "".join(
        t.get_text().split(" (")[0]
        for lg in legends
        for t in lg.get_texts()
        if "qp" in t.get_text()
    ), f"{name}: a code name in the legend"


def test_report_of_a_tiny_run_opens_with_its_guarantees_and_describes_its_figures(tmp_path, saved):
    study = tmp_path / "figures.toml"
    study.write_text(SUITE)
    out = tmp_path / "run"
    assert main(["run", str(study), "--out", str(out), "--quiet"]) == 0
    drawn = {"failure_vs_delta_minus_alpha.png", "error_vs_pushes.png", "regions.png"}
    assert drawn | {"final_error_per_category.png"} <= set(saved)
    for name, fig in saved.items():
        assert_described(name, fig)
    labels = [t.get_text() for t in saved["error_vs_pushes.png"].axes[0].get_legend().get_texts()]
    assert "EVT-CoM +C_n" in labels and "EVT-CoM C_p" in labels
    assert any("centroid" in label for label in labels)
    assert "N = 6" in saved["error_vs_pushes.png"].axes[0].get_title()
    failure = saved["failure_vs_delta_minus_alpha.png"].axes[0]
    texts = [t.get_text() for t in failure.get_legend().get_texts()]
    assert any("theta_e" in t for t in texts) and "delta = alpha" in texts
    assert 3.0 in [
        line.get_xdata()[0] for line in failure.get_lines() if line.get_linestyle() == ":"
    ]

    part = (out / "votes" / "report.md").read_text()
    assert part.startswith("# Study `votes`: single_push\n\n## Guarantees measured\n")
    assert "| EVT 1 with +C_n: one update keeps the true CoM | 6/6 = 100.00% (95% CI" in part
    assert "- run time: " in part and " s wall from the manifest's `created`" in part
    assert "- machine: devices " in part
    suite = (out / "report.md").read_text()
    head = suite.split("<a id=")[0]
    assert "## Guarantees measured (every part)" in head
    assert (
        "| [estimates](#estimates) | EVT-CoM +C_n: true CoM in the region after every push" in head
    )
    assert "| holds |" in head


def test_translation_figures_draw_their_goals_and_condition(tmp_path, saved):
    rng = np.random.default_rng(0)
    n = 12
    r = {
        "category": np.array(["convex_polygonal", "concave_curved"] * (n // 2)),
        "translation_error_mm": rng.uniform(0, 3, n),
        "rotation_error_deg": rng.uniform(0, 2, n),
    }
    assert report.translation_joint(r, np.ones(n, bool), report.FigureDir(tmp_path)) == (
        "translation_joint.png"
    )
    fig = saved["translation_joint.png"]
    assert_described("translation_joint", fig)
    ax = fig.axes[0]
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "goal: 2 mm" in texts and "goal: 1 deg" in texts
    assert "convex polygonal (N = 6)" in texts
    results = {
        "planned": np.ones(n, bool),
        "alpha_over_delta": np.linspace(0.5, 4, n),
        "translated": np.arange(n) > 2,
    }
    report.friction_condition_section(results, np.ones(n, bool), report.FigureDir(tmp_path))
    fig = saved["translation_vs_alpha_over_delta.png"]
    assert_described("translation_vs_alpha_over_delta", fig)
    assert f"N = {n}" in fig.axes[0].get_title()


@pytest.mark.parametrize("suffix", [".png", ".svg", ".pdf"])
def test_plot_writes_the_format_its_suffix_names(tmp_path, suffix):
    import matplotlib.pyplot as plt

    from evtjax.commands.flags import png_path

    path = png_path(tmp_path / f"figure{suffix}", "--plot")
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    report.savefig(fig, path)
    head = path.read_bytes()[:8]
    assert {".png": b"\x89PNG", ".svg": b"<?xml", ".pdf": b"%PDF"}[suffix] in head


def test_plot_refuses_other_suffixes_and_adds_png(tmp_path):
    from evtjax.commands.flags import png_path

    assert png_path(tmp_path / "regions", "--plot").name == "regions.png"
    with pytest.raises(EvtjaxError, match=r"--plot: expected a \.png, \.svg or \.pdf file name"):
        png_path(tmp_path / "x.jpg", "--plot")
