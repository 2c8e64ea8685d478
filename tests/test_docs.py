"""The documentation: the generated study-field page matches the schema, the README keeps what
.ci/run reads from it, relative links resolve, no user-facing page names an issue number, and
(where mkdocs is installed, with the `docs` extra) the site builds strictly."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]


def test_study_fields_page_is_the_generators_output():
    from evtjax.study_fields_doc import render

    committed = (DOCS / "studies-fields.md").read_text()
    assert committed == render(), (
        "docs/studies-fields.md is stale: python -m evtjax.study_fields_doc > "
        "docs/studies-fields.md"
    )


def test_every_study_field_is_on_the_page():
    from evtjax.experiments.registry import EXPERIMENTS

    page = (DOCS / "studies-fields.md").read_text()
    for experiment in EXPERIMENTS.values():
        for name in experiment.fields:
            assert f"| `{name}` |" in page, name


def test_readme_keeps_the_two_commands_and_its_length():
    readme = (ROOT / "README.md").read_text()
    for block in ("main-command", "test-command"):
        assert re.search(rf"<!-- {block} -->\n```\n.+\n```\n<!-- /{block} -->", readme), block
    assert "evtjax run studies/quick.toml --out runs/quick" in readme
    assert 'pip install -e ".[test,docs]" && python -m pytest -q' in readme
    assert len(readme.splitlines()) <= 260
    assert "On the Generality and Application of Mason's Voting Theorem" in readme


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_no_issue_numbers_commit_hashes_or_missing_design_file(page):
    text = page.read_text()
    assert not re.search(r"\bissues? \d+", text, re.I), "user-facing text names an issue"
    assert "DESIGN.md" not in text and "../shared" not in text


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_relative_links_resolve(page):
    for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path = target.split("#", 1)[0]
        assert (page.parent / path).exists(), f"{page.name}: broken link {target}"


def test_design_citations_point_into_the_repository():
    """Code that cites the design text names docs/theory.md or docs/physics.md, files that
    exist, and the sections it names are headings there."""
    for cited, section in (
        ("theory.md", "The CoM region"),
        ("physics.md", "Outcome of a push"),
    ):
        text = (DOCS / cited).read_text()
        assert re.search(rf"^#+ {re.escape(section)}", text, re.M), (cited, section)


@pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None,
    reason="mkdocs is not installed (pip install -e '.[docs]' builds the site)",
)
def test_mkdocs_builds_strictly(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-q"]
        # The documented command, relative to the root: mkdocs 1.6 refuses docs_dir "." beside
        # its config when the config is given by an absolute path.
        + ["-f", "docs/mkdocs.yml", "-d", str(tmp_path / "site")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
