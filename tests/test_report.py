"""The report: the appendix table beside the paper's numbers (marked where ours is worse), the
tau table, figures that exist and are inlined in a self-contained HTML page that a headless
browser opens without errors, every number in CSV and JSON, unfinished runs never scored."""

import csv
import json
import re
import shutil
import subprocess

import pytest

from symoden_bench import report, runner, sweep, tables
from symoden_bench.store import file_sha256


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    out = tmp_path_factory.mktemp("store")
    preset = sweep.load("smoke", ['sweep.tasks=["pendulum-qp", "pendulum-embed"]',
                                  'sweep.models=["symoden", "naive", "hnn"]'])
    runner.run_sweep(preset, out, workers=2, threads=1, progress=False)
    tau = sweep.load("smoke", ['sweep.tasks=["pendulum-embed"]', 'sweep.models=["symoden"]',
                               "sweep.tau=[1, 3]"])
    runner.run_sweep(tau, out, workers=2, threads=1, progress=False)
    sizes = sweep.load("smoke", ['sweep.tasks=["pendulum-embed"]', 'sweep.models=["symoden"]',
                                 "sweep.n_train=[4, 8]"])
    runner.run_sweep(sizes, out, workers=2, threads=1, progress=False)
    hnn = sweep.load("smoke", ['sweep.tasks=["pendulum-qp-annulus", "pendulum-qp-rectangle"]',
                               'sweep.models=["unstructured", "hnn"]', "sweep.tau=[1]"])
    runner.run_sweep(hnn, out, workers=2, threads=1, progress=False)
    (out / "runs" / "pendulum-embed.naive.half-written").mkdir()     # as an interrupted run
    return out


def test_report_tables_and_files(store):
    out = report.write(store)
    md = (out / "report.md").read_text()
    table = md.split("## The appendix table")[1].split("## ")[0]
    assert "annulus" not in table and "rectangle" not in table     # ablations: their own table
    lines = [ln.strip("|").split(" | ") for ln in table.splitlines() if ln.startswith("|")]
    header, rows = [c.strip() for c in lines[0]], {(r[0].strip(), r[1].strip()): r
                                                   for r in lines[2:]}
    assert header[:5] == ["task", "split", "naive ours", "naive paper", "naive ratio"]
    data = json.loads((out / "results.json").read_text())
    for cell in data["table"]:          # every cell: ours, the paper's and their ratio, apart
        row = rows[(cell["task"], cell["split"])]
        k = header.index(f"{cell['family']} ours")
        assert row[k].strip("* ") == tables.fmt(cell["mean"])
        assert row[k + 1] == tables.fmt(cell["paper_mean"])
        if cell["paper_mean"]:
            ratio = cell["mean"] / cell["paper_mean"]
            assert row[k + 2].strip() == tables.fmt_ratio(ratio) and ratio == cell["ratio"]
    sym = rows[("pendulum-embed", "test")][header.index("symoden paper")]
    assert sym == "0.052"                           # task 2 SymODEN test, the paper's mean
    for (task, split), row in rows.items():         # one best per row, the lowest of its row
        ours = {h: float(row[i].strip("* ")) for i, h in enumerate(header) if h.endswith("ours")
                and row[i].strip("* ") != "-"}
        best = [h for i, h in enumerate(header) if h.endswith("ours") and row[i].startswith("**")]
        assert best == ([min(ours, key=ours.get)] if len(ours) > 1 else []), (task, split, row)
    assert "## Time horizon" in md and "0.579" in md and "0.098" in md
    assert "## HNN ablation" in md and "441" in md and "2.621e+04" in md
    assert (out / "figures" / "vs-paper.png").stat().st_size > 5000
    for name in re.findall(r"\(figures/([^)]+\.png)\)", md):
        assert (out / "figures" / name).stat().st_size > 5000
    assert (out / "figures" / "pendulum-embed-learned.png").exists()
    assert (out / "figures" / "pendulum-embed-sizes.png").stat().st_size > 5000
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == len(list((store / "runs").iterdir()))
    half = [r for r in rows if r["id"] == "pendulum-embed.naive.half-written"]
    assert half[0]["status"] == "unfinished" and half[0]["test_mean"] == ""
    finished = [r for r in data["runs"] if r["status"] == "finished"]
    assert all(r["test_mean"] > 0 for r in finished)
    assert data["provenance"]["dependencies"]["mujoco"]


def test_the_energy_table_gives_each_cells_energy_error_and_training_time(store):
    """Per task and family: the mean over seeds of the energy error along the unforced
    predictions and of the training wall time. On these undamped tasks the energy error is the
    drift from E(0) to within the truth's own drift (both start at the true state), which is
    what the table shows for runs scored before the error was recorded."""
    md = (report.write(store) / "report.md").read_text()
    table = md.split("## Energy error and training time per cell")[1].split("## ")[0]
    lines = [ln.strip("|").split(" | ") for ln in table.splitlines() if ln.startswith("|")]
    header = [c.strip() for c in lines[0]]
    assert header == ["task", "family", "test", "prediction", "energy error (J)",
                      "training time (s)", "processor"]
    cells = {(c["task"], c["family"]): c["runs"]
             for c in json.loads((store / "report" / "results.json").read_text())["table"]}
    assert len(lines) - 2 == len(cells) >= 5
    for row in lines[2:]:
        mine = [store / "runs" / i for i in cells[row[0].strip(), row[1].strip()]]
        ms = [json.loads((d / "metrics.json").read_text()) for d in mine]
        for m in ms:
            gap = abs(m["energy_error_unforced"]["mean"] - m["energy_drift_unforced"]["mean"])
            assert gap <= m["energy_drift_unforced"]["ground_truth_max"] + 1e-12
        error = sum(m["energy_error_unforced"]["mean"] for m in ms) / len(ms)
        wall = sum(json.loads((d / "result.json").read_text())["train_wall_s"]
                   for d in mine) / len(mine)
        assert row[4].strip() == tables.fmt(error) and row[5].strip() == f"{wall:,.0f}"


def test_html_is_self_contained(store):
    page = (report.write(store) / "report.html").read_text()
    srcs = [s for s in re.findall(r'src="([^"]*)"', page) if not s.startswith("data:image/gif")]
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert len(srcs) == len(list((store / "report" / "figures").glob("*.png")))
    assert "class=worse" in page and "class=best" in page


def test_cells_without_a_finished_run_say_why_and_the_rest_is_written(store, tmp_path, capsys):
    """A failed run, a run whose folder is gone, a finished run whose metrics.json was cut short
    and one whose spec.json was edited each mark their cell; the other cells keep their numbers; results.json stays strict
    JSON with a non-finite number in a run's metrics."""
    s = tmp_path / "s"
    shutil.copytree(store, s)
    runs = {d.name.split(".")[:2][1] + "@" + d.name.split(".")[0]: d
            for d in (s / "runs").iterdir() if d.name.count(".") == 5 and ".n4.tau2." in d.name}
    failed, gone, cut = (runs[k] for k in ("naive@pendulum-qp", "symoden@pendulum-qp",
                                          "naive@pendulum-embed"))
    (failed / "result.json").write_text(json.dumps({"status": "failed", "reason": "boom"}))
    edited = runs["hnn@pendulum-qp"] / "spec.json"            # no longer the run its name says
    spec = json.loads(edited.read_text())
    spec["config"]["epochs"] += 1
    edited.write_text(json.dumps(spec))
    shutil.rmtree(gone)
    text = (cut / "metrics.json").read_text()
    (cut / "metrics.json").write_text(text[: len(text) // 2])
    m = runs["symoden@pendulum-embed"] / "metrics.json"
    before = m.read_text()
    after = before.replace('"energy_drift_unforced": {\n  "mean": ',
                           '"energy_drift_unforced": {\n  "mean": NaN, "x": ', 1)
    assert after != before
    _rewrite(m, after)
    out = report.write(s)
    err = capsys.readouterr().err
    assert f"{cut}: metrics.json does not match its SHA-256" in err
    assert "not the folder's name" in err
    table = {(c["task"], c["family"], c["split"]): c for c in
             json.loads((out / "results.json").read_text(), parse_constant=_no_constants)["table"]}
    assert table[("pendulum-qp", "naive", "test")]["status"] == "failed"
    assert table[("pendulum-qp", "symoden", "test")]["status"] == "missing"
    assert table[("pendulum-embed", "naive", "test")]["status"] == "damaged"
    assert table[("pendulum-qp", "hnn", "test")]["status"] == "mismatched"
    assert table[("pendulum-embed", "symoden", "test")]["mean"] > 0       # the rest: scored
    md = (out / "report.md").read_text()
    for status in ("failed", "missing", "damaged", "mismatched"):
        assert f"| {status} |" in md.split("## The appendix table")[1].split("## ")[0]


def test_runs_resumed_on_another_machine_are_named_with_theirs(store, tmp_path):
    """A store whose runs' last sittings were on two processors: the report named the first
    run's for all of them; each run's row, and the provenance, name both."""
    s = tmp_path / "s"
    shutil.copytree(store, s)
    moved = sorted(d for d in (s / "runs").iterdir() if (d / "provenance.json").exists())[0]
    prov = json.loads((moved / "provenance.json").read_text())
    here = prov["machine"]["cpu"]
    prov["machine"]["cpu"] = "Other CPU"
    _rewrite(moved / "provenance.json", json.dumps(prov))
    md = (report.write(s) / "report.md").read_text()
    runs = md.split("## Runs")[1].split("## ")[0]
    rows = {r.split(" | ")[0].strip("| "): r for r in runs.splitlines() if r.startswith("| ")}
    assert "| Other CPU |" in rows[moved.name]
    others = [r for k, r in rows.items()
              if k != moved.name and (s / "runs" / k / "provenance.json").exists()]
    assert others and all(f"| {here} |" in r for r in others)
    n = sum(1 for d in (s / "runs").iterdir() if (d / "provenance.json").exists())
    provenance = md.split("## Provenance")[1]
    assert f"Other CPU, {prov['machine']['cores']} cores" in provenance and "(1 run)" in provenance
    assert f"{here}, " in provenance and f"({n - 1} runs)" in provenance


def _rewrite(path, text):
    """Write ``text`` to a run's file as the run would have: its SHA-256 in result.json follows."""
    path.write_text(text)
    result = json.loads((path.parent / "result.json").read_text())
    result["files"][path.name] = file_sha256(path)
    (path.parent / "result.json").write_text(json.dumps(result))


def _no_constants(name):
    raise ValueError(f"not strict JSON: {name}")


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

_PROBE = """<script>window.__errors=[];window.addEventListener('error',e=>window.__errors.push(
String(e.message||e.target&&e.target.src)),true);window.addEventListener('load',()=>{const im=
[...document.images];document.title='images='+im.length+' broken='+im.filter(i=>!i.complete||
i.naturalWidth===0).length+' errors='+window.__errors.length;});</script>"""


@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install chromium)")
def test_report_opens_in_headless_chromium(store, tmp_path):
    page = (report.write(store) / "report.html").read_text()
    probe = tmp_path / "probe.html"
    probe.write_text(page.replace("<head>", "<head>" + _PROBE, 1))
    dom = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
         "--no-first-run", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000",
         "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120).stdout
    title = re.search(r"<title>(.*?)</title>", dom).group(1)
    n = len(list((store / "report" / "figures").glob("*.png")))
    n += len(list((store / "runs").glob("*/*.gif")))              # control videos, if any
    assert title == f"images={n} broken=0 errors=0", title


def test_control_results_and_videos_are_reported(store, tmp_path):
    """A controller built from a run's model, driven in MuJoCo (`symoden-bench control --run`),
    shows in the report with its video inlined (the smoke model is too crude to swing up: the
    report says so)."""
    from symoden_bench import cli
    from symoden_bench.closedloop import record, scenarios
    run = next((store / "runs").glob("pendulum-embed.symoden.n4.tau2.*"))
    video = run / "pendulum-swingup.gif"
    rc = cli.main(["control", "--task", "pendulum-embed", "--run", str(run), "--video", str(video)])
    result = json.loads((run / "control-pendulum-swingup.json").read_text())
    assert rc == (0 if result["success"] else 1) and video.stat().st_size > 1000
    out = report.write(store)
    md = (out / "report.md").read_text()
    assert "## Control from learned models" in md and f"runs/{run.name}/pendulum-swingup.gif" in md
    page = (out / "report.html").read_text()
    assert 'src="data:image/gif;base64,' in page
    data = json.loads((out / "results.json").read_text())["control"]
    assert data[0]["scenario"] == "pendulum-swingup" and data[0]["success"] == result["success"]
    law = scenarios.get("pendulum-swingup").law
    assert record.law_text(result) == f"K_d = {law['K_d']:g} on p" and \
        record.law_text(result) in md                               # the damping it ran with
    # another gain is a result of its own: the scenario's stays
    assert law["K_d"] != 3
    cli.main(["control", "--task", "pendulum-embed", "--run", str(run), "--K-d", "3"])
    other = json.loads((run / "control-pendulum-swingup-Kd3.json").read_text())
    assert other["law"]["K_d"] == 3.0
    assert json.loads((run / "control-pendulum-swingup.json").read_text()) == result
    (run / "pendulum-swingup-Kd3.gif").write_bytes(video.read_bytes())
    out = report.write(store)
    md = (out / "report.md").read_text()
    assert "pendulum-swingup-Kd3" in md and "K_d = 3 on p" in md
    videos = {c["scenario"]: c["videos"] for c in
              json.loads((out / "results.json").read_text())["control"]}
    assert videos == {"pendulum-swingup": [f"runs/{run.name}/pendulum-swingup.gif"],
                      "pendulum-swingup-Kd3": [f"runs/{run.name}/pendulum-swingup-Kd3.gif"]}


def test_a_markdown_table_keeps_a_pipe_inside_its_cell():
    # "peak |u|" heads a column of the control table: unescaped, its pipes split it in three
    from symoden_bench import markup
    lines = markup.table_md(["peak |u|", "held"], [["|2.0|", "20/20"]]).splitlines()
    assert [len(re.split(r"(?<!\\)\|", line)) for line in lines] == [4, 4, 4]
