"""The report's per-object breakdown and its `[report] format`: each guarantee's k/n and 95%
interval per object equals the counts and the Clopper–Pearson interval computed here from the
results table (scipy's beta quantiles, not evtjax.stats); the formats a study names are the
files its report writes and links; a bad format is one error naming the file and the field."""

from __future__ import annotations

import io
from contextlib import redirect_stderr

import numpy as np
import pytest
from scipy import stats as scipy_stats

from evtjax.cli import main
from evtjax.errors import EvtjaxError
from evtjax.report import per_object_lines
from evtjax.study.loading import load_studies
from evtjax.study.store import read_results

# A suite whose [report] the part inherits: svg and pdf, no png. The ideal MVT engine: no physics.
SUITE = """\
name = "formats"
objects = ["rectangle", "l-shape"]
trials = 8
chunk_size = 8
seed = 5

[report]
format = ["svg", "pdf"]

[[parts]]
name = "votes"
experiment = "single_push"
[parts.physics]
engine = "mvt"
[parts.assumed]
delta_deg = {uniform = [0.0, 12.0]}
"""

MAGIC = {"png": b"\x89PNG", "svg": b"<?xml", "pdf": b"%PDF"}


def expected_cell(held: np.ndarray) -> str:
    """'k/n = p% (95% CI lo–hi%)' with the two-sided Clopper–Pearson interval from scipy."""
    k, n = int(held.sum()), held.size
    low = 0.0 if k == 0 else scipy_stats.beta.ppf(0.025, k, n - k + 1)
    high = 1.0 if k == n else scipy_stats.beta.ppf(0.975, k + 1, n - k)
    return f"{k}/{n} = {100 * k / n:.2f}% (95% CI {100 * low:.2f}–{100 * high:.2f}%)"


def breakdown_rows(text: str) -> dict[tuple[str, str], list[str]]:
    """The per-object table of a report: (guarantee, object) -> the row's cells."""
    section = text.split("Guarantees per object\n", 1)[1].split("\n#", 1)[0]
    rows = [line.strip("|").split(" | ") for line in section.splitlines() if line.startswith("| ")]
    return {(r[0].strip(), r[1].strip("` ")): [c.strip() for c in r] for r in rows[1:]}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("formats")
    (root / "formats.toml").write_text(SUITE)
    assert main(["run", str(root / "formats.toml"), "--out", str(root / "out"), "--quiet"]) == 0
    return root


def test_per_object_breakdown_matches_counts_from_the_results_table(run):
    part = run / "out" / "votes"
    text = (part / "report.md").read_text()
    rows = breakdown_rows(text)
    r = read_results(part)
    ok = ~np.asarray(r["broken"], bool)
    for name in ("rectangle", "l-shape"):
        mine = ok & (r["object"] == name)
        band = rows[("EVT 1 with +C_n: one update keeps the true CoM", name)]
        assert band[3] == expected_cell(r["kept_band"][mine].astype(bool))
        sound = mine & r["evt1_sound"].astype(bool)
        evt1 = rows[("EVT 1 with C_p: one update keeps the true CoM", name)]
        assert evt1[3] == expected_cell(r["kept_evt1"][sound].astype(bool))
    assert rows[("EVT 1 with +C_n: one update keeps the true CoM", "l-shape")][2] == (
        "concave polygonal"
    )


def test_per_object_breakdown_names_the_object_that_breaks_a_guarantee():
    # friction_condition's guarantee: a planned push with alpha >= 2 delta translates. The
    # hexagon fails it twice, the rectangle never; a broken rollout of the hexagon is left out.
    n = 12
    objects = np.array(["rectangle"] * n + ["hexagon"] * n)
    ratio = np.tile(np.linspace(1.0, 3.5, n), 2)
    translated = np.ones(2 * n, bool)
    translated[[n + 8, n + 10]] = False
    broken = np.zeros(2 * n, bool)
    broken[n + 11] = True
    planned = np.ones(2 * n, bool)
    planned[3] = False
    results = {
        "object": objects,
        "planned": planned,
        "alpha_over_delta": ratio,
        "translated": translated,
    }
    lines = per_object_lines("friction_condition", results, ~broken)
    rows = breakdown_rows("\n".join(lines))
    guarantee = "modified ZMTEP: a planned push translates (rotation within the threshold)"
    for name in ("rectangle", "hexagon"):
        m = (objects == name) & ~broken & planned & (ratio >= 2)
        row = rows[(guarantee, name)]
        assert row[3] == expected_cell(translated[m])
    assert rows[(guarantee, "rectangle")][4] == "holds"
    assert rows[(guarantee, "hexagon")][4].startswith("**violated** (2 of ")


def test_report_writes_and_links_the_formats_the_study_names(run):
    part = run / "out" / "votes"
    for suffix in ("svg", "pdf"):
        figure = part / f"failure_vs_delta_minus_alpha.{suffix}"
        assert MAGIC[suffix] in figure.read_bytes()[:8], figure
    assert not list(part.glob("*.png"))
    assert "](failure_vs_delta_minus_alpha.svg)" in (part / "report.md").read_text()
    assert "](votes/failure_vs_delta_minus_alpha.svg)" in (run / "out" / "report.md").read_text()


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ('name = "s"\nexperiment = "single_push"\nobjects = ["rectangle"]\ntrials = 2\n', ""),
        (SUITE, "parts[0]."),
    ],
)
def test_a_bad_format_is_one_error_naming_the_file_field_and_choices(tmp_path, table, field):
    path = tmp_path / "bad.toml"
    if "[report]" in table:
        path.write_text(table.replace('format = ["svg", "pdf"]', 'format = ["svg", "jpg"]'))
        got = "['svg', 'jpg']"
    else:
        path.write_text(table + '[report]\nformat = "jpg"\n')
        got = "'jpg'"
    with pytest.raises(EvtjaxError) as err:
        load_studies(path)
    expected = f"{path}: {field}report.format: expected a list of png, svg, pdf, got {got}"
    assert str(err.value) == expected
    stderr = io.StringIO()
    with redirect_stderr(stderr):
        assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    lines = stderr.getvalue().strip().splitlines()
    assert len(lines) == 1 and expected in lines[0]


def test_report_refuses_a_format_made_bad_after_the_run(run, tmp_path):
    # The report reads [report] from the study file again: a typo there is refused, not
    # silently replaced by the default.
    study = run / "formats.toml"
    good = study.read_text()
    study.write_text(good.replace('["svg", "pdf"]', '["svg", "gif"]'))
    stderr = io.StringIO()
    try:
        with redirect_stderr(stderr):
            assert main(["report", str(run / "out" / "votes")]) == 2
    finally:
        study.write_text(good)
    (line,) = stderr.getvalue().strip().splitlines()
    assert f"{study}: parts[0].report.format: expected a list of png, svg, pdf" in line
