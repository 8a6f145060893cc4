"""The committed reference stores (docs/results/paper, tau, hnn, hnn-wd0, quick): each holds
exactly its preset's runs, each finished run keeps its model and no checkpoint, and the report
rebuilt from the store has the committed report's tables (and the README the paper store's
headline table); the quick store's control cells are what a new user's `run quick` gives."""

import json
from pathlib import Path

import pytest
import torch

from symoden_bench import models, report, store, sweep

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
# store -> (preset, overrides); the paper store holds seed 0 of the appendix table
STORES = {"paper": ("paper", ["sweep.seeds=[0]"]), "tau": ("tau", []), "hnn": ("hnn", []),
          "hnn-wd0": ("hnn", ["train.weight_decay=0"]), "quick": ("quick", [])}
# store -> the families whose cells a campaign is still filling in: their runs, and only theirs,
# may be missing; strict: once none is, the test fails until the entry is removed
IN_PROGRESS = {"paper": {"dissipative", "lnn", "delan"}}


def _preset(name):
    preset, overrides = STORES[name]
    return sweep.load(preset, overrides)


@pytest.mark.parametrize("name", STORES)
def test_a_committed_store_holds_only_its_presets_runs_with_their_models(name):
    out = RESULTS / name
    c = store.check(out, _preset(name))
    assert c.consistent, (c.mismatched, c.extra)
    assert c.done, f"{out}: no finished run"
    for run_id in c.done:
        d = out / "runs" / run_id
        result = json.loads((d / "result.json").read_text())
        assert result["status"] == "finished", (run_id, result.get("reason"))
        assert not (d / "checkpoint.pt").exists()
        assert result["peak_rss_scope"] == "run" and result["peak_rss_MiB"] > 100
        model = models.load(d / "model.pt")
        assert all(p.dtype == torch.float32 for p in model.parameters())


@pytest.mark.parametrize("name", STORES)
def test_a_committed_store_is_complete(name):
    c = store.check(RESULTS / name, _preset(name))
    filling = IN_PROGRESS.get(name, set())
    if not filling:
        assert c.complete, f"missing {c.missing}, unfinished {c.unfinished}"
        return
    absent = [*c.missing, *c.unfinished]
    families = {run_id.split(".")[1] for run_id in absent}
    assert absent, f"{name} is complete: remove its IN_PROGRESS entry"
    assert families <= filling, f"missing runs of families not in progress: {absent}"


def _tables(md: str) -> list[str]:
    return [line for line in md.splitlines() if line.startswith("|")]


@pytest.mark.parametrize("name", STORES)
def test_the_report_rebuilds_from_the_store_with_the_same_tables(name, tmp_path):
    committed = (RESULTS / name / "report" / "report.md").read_text()
    rebuilt = (report.write(RESULTS / name, tmp_path / "report", video=False) /
               "report.md").read_text()
    assert _tables(rebuilt) == _tables(committed)


def test_the_quick_stores_cells_swing_the_learned_pendulum_up_from_its_own_models():
    # the README's promise for `run quick`: its learned pendulum is swung up by the scenario's
    # default law, each cell names the store's own model by its SHA-256, and every scenario has
    # its video grid
    from symoden_bench.closedloop import cellstore
    out = RESULTS / "quick"
    cells = {c["key"]: c for c in cellstore.collect(out) if c["current"]}
    assert {k[0] for k in cells} == {"pendulum-swingup", "cartpole-fa-upright",
                                     "acrobot-fa-upright"}
    assert cells["pendulum-swingup", "symoden", "energy-shaping"]["row"]["held"] >= 19
    for c in cells.values():
        model = c["spec"]["model"]
        assert model["store"] == "."
        assert store.file_sha256(out / "runs" / model["run"] / "model.pt") == model["sha256"]
    for name in ("pendulum-swingup", "cartpole-fa-upright", "acrobot-fa-upright"):
        assert (out / "report" / f"video-{name}.mp4").stat().st_size > 10_000


PAGES = (ROOT / "README.md", ROOT / "docs" / "index.md")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_the_readme_and_home_page_show_the_paper_stores_headline_table(page):
    table = report.reference_table(RESULTS / "paper", _preset("paper"))
    assert table in page.read_text(), \
        f"{page.name}'s reference table is stale: python docs/results/paper/readme_table.py --write"
