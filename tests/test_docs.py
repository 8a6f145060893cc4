"""The documentation: the MkDocs site builds with --strict (every link, anchor and nav entry
resolves, every docstring of the API reference renders), a broken link does fail that build, and
the README stays short, links only to files that exist and shows the test command CI runs."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def _build(config: Path, site: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
                           str(config), "--site-dir", str(site)], cwd=config.parent, env=env,
                          capture_output=True, text=True, timeout=300)


def test_the_site_builds_strict_with_the_api_reference(tmp_path):
    r = _build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert r.returncode == 0, r.stderr[-4000:]
    site = tmp_path / "site"
    assert "Symplectic ODE-Net" in (site / "paper" / "index.html").read_text()
    api = (site / "api" / "models" / "index.html").read_text()
    # rendered from the docstrings, not written by hand
    assert "PositiveDefinite" in api and "VectorField" in api
    assert not list(site.rglob("*.pt")), "model files leaked into the site"


def test_a_broken_link_fails_the_strict_build(tmp_path):
    shutil.copy(ROOT / "mkdocs.yml", tmp_path / "mkdocs.yml")
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    for package in ("symoden_bench", "baselines"):          # what the API pages document
        (tmp_path / package).symlink_to(ROOT / package)
    page = tmp_path / "docs" / "tasks.md"
    page.write_text(page.read_text() + "\nSee [the missing page](no-such-page.md).\n")
    r = _build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert r.returncode != 0
    assert "no-such-page.md" in r.stderr


def test_the_readme_is_short_and_its_links_resolve():
    text = README.read_text()
    assert len(text.encode()) <= 12_000
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    assert targets
    for target in targets:
        if "://" in target or target.startswith("#"):
            continue
        assert (ROOT / target.split("#")[0]).exists(), f"README links to a missing {target}"


def _lines(path: Path) -> list[str]:
    return [line.strip() for line in path.read_text().splitlines()]


def test_the_readme_shows_the_test_command_ci_runs():
    ci = [line for line in _lines(ROOT / ".ci" / "run") if "-m pytest" in line]
    assert len(ci) == 1, ci
    assert ci[0] in _lines(README), ci[0]
    assert ci[0] in _lines(ROOT / "docs" / "tests.md"), ci[0]
