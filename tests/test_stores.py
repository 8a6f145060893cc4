"""The committed reference stores (docs/results/paper, tau, hnn, hnn-wd0, quick): each holds
exactly its preset's runs, each finished run keeps its model (or, in a store that keeps none,
its model's SHA-256, and its spec remakes its numbers) and no checkpoint, and the report
rebuilt from the store has the committed report's tables (and the README the paper store's
headline table); the quick store's control cells are what a new user's `run quick` gives; the
control store (docs/results/control) is of one clean commit, its cells name their models' files,
its report rebuilds, and the README, home page and control page show its table."""

import json
from pathlib import Path

import pytest
import torch

from symoden_bench import models, report, runner, store, sweep

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
# store -> (preset, overrides); the paper store holds seed 0 of the appendix table
STORES = {"paper": ("paper", ["sweep.seeds=[0]"]), "tau": ("tau", []), "hnn": ("hnn", []),
          "hnn-wd0": ("hnn", ["train.weight_decay=0"]), "quick": ("quick", []),
          "stress": ("stress", [])}
# store -> the families whose cells a campaign is still filling in: their runs, and only theirs,
# may be missing; strict: once none is, the test fails until the entry is removed
IN_PROGRESS = {"paper": {"dissipative", "lnn", "delan"},
               "stress": {"naive", "unstructured", "geometric", "symoden", "hnn", "dissipative",
                          "lnn", "delan"}}


def _preset(name):
    preset, overrides = STORES[name]
    return sweep.load(preset, overrides)


# stores that keep their runs' numbers, not their models (copy_finished.py --without-models):
# the stress store's 390 models would be 0.8 GiB, and each of its runs is remade in minutes
WITHOUT_MODELS = {"stress"}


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
        if name in WITHOUT_MODELS:
            assert not (d / "model.pt").exists() and "model.pt" not in result["files"]
            assert len(result["model_left_out"]) == 64, run_id
            continue
        model = models.load(d / "model.pt")
        assert all(p.dtype == torch.float32 for p in model.parameters())


@pytest.mark.parametrize("name", sorted(WITHOUT_MODELS))
def test_a_store_without_models_remakes_its_quickest_run_from_its_spec_alone(name, tmp_path):
    """The spec.json a store keeps is enough to remake its numbers: the quickest run, retrained
    and scored again, gives the committed errors to 1e-4 (relative: the processor and its
    kernels may differ; here, on the run's own AMD EPYC with one thread, every bit was the same
    and the model's SHA-256 its ``model_left_out``; on two threads the errors moved 5e-7)."""
    done = [r for r in map(store.read_run, store.run_dirs(RESULTS / name))
            if r.status == "finished"]
    quickest = min(done, key=lambda r: r.result["train_wall_s"])
    result = runner.execute(quickest.spec, str(tmp_path / quickest.id), 1)
    assert result["status"] == "finished", result.get("reason")
    again = json.loads((tmp_path / quickest.id / "metrics.json").read_text())
    assert again["dataset"] == quickest.metrics["dataset"]
    for split in ("train", "test", "prediction"):
        assert again[split]["mean"] == pytest.approx(quickest.metrics[split]["mean"], rel=1e-4)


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


def _control_cells():
    from symoden_bench.closedloop import cellstore
    return [c for c in cellstore.collect(RESULTS / "control") if c["current"]]


def test_the_control_stores_cells_are_of_one_clean_commit_and_name_their_models_file():
    # docs/results/control: its 42 nominal cells are one control-bench call, its robustness cells
    # later calls, all at one clean commit; a cell's model is the file its SHA-256 names, in the
    # store its spec names (the paper store's seed-0 runs, control-models, the SAC policies)
    from symoden_bench.closedloop import cellstore, page
    from symoden_bench.closedloop.cells import ModelRun
    cells = _control_cells()
    assert sum(page.is_nominal(c) for c in cells) >= 42
    code = {(c["provenance"]["code"]["git_commit"], c["provenance"]["code"]["git_dirty"])
            for c in cells}
    assert len(code) == 1 and next(iter(code))[1] is False, code
    for c in cells:
        model = c["spec"]["model"]
        if c["key"][1] == "truth":
            assert model is None
            continue
        d = cellstore.model_folder(model, home=RESULTS / "control")
        f = ModelRun(d, c["key"][1], None, True).file             # model.pt or sac.zip
        assert store.file_sha256(f) == model["sha256"], c["id"]


@pytest.mark.parametrize("scenario", ["pendulum-swingup", "cartpole-fa-upright",
                                      "acrobot-fa-upright"])
def test_learned_symoden_and_the_truth_hold_the_fully_actuated_scenarios(scenario):
    # the benchmark's claim for the fully-actuated scenarios: the energy-shaping law from
    # SymODEN's learned M^-1, V and g holds at least 19 of the 20 starts, as the true model's does
    held = {c["key"][1]: c["row"]["held"] for c in _control_cells()
            if c["key"][0] == scenario and c["key"][2] == "energy-shaping"}
    assert held["truth"] >= 19 and held["symoden"] >= 19, held


def test_the_control_report_rebuilds_from_the_store_with_the_same_tables(tmp_path):
    committed = (RESULTS / "control" / "report" / "report.md").read_text()
    rebuilt = (report.write(RESULTS / "control", tmp_path / "report", video=False) /
               "report.md").read_text()
    assert _tables(rebuilt) == _tables(committed)


@pytest.mark.parametrize("page", [*PAGES, ROOT / "docs" / "control.md"], ids=lambda p: p.name)
def test_the_readme_home_page_and_control_page_show_the_control_stores_table(page):
    from symoden_bench.closedloop import page as control_page
    tables = [control_page.headline_table(RESULTS / "control")]
    if page.name == "control.md":                 # and the robustness variants' table
        tables.append(control_page.headline_table(RESULTS / "control", robustness=True))
    for table in tables:
        assert table in page.read_text(), f"{page.name}'s control table is stale: python " \
                                          f"docs/results/control/readme_table.py --write"
