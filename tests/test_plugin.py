"""Bring your own family, no fork: the example package of docs/examples/second-order, installed
offline into a folder of its own, is a family everywhere a name is taken (families, a preset's
sweep and its report, the control benchmark), while neither symoden_bench's source nor this
environment changes; a 'module:Class' string works without installing; a broken family fails
in one line that names it."""

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from symoden_bench import models

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "docs" / "examples" / "second-order"


def _tree_digest() -> str:
    h = hashlib.sha256()
    for d in ("symoden_bench", "baselines"):
        for p in sorted((ROOT / d).rglob("*.py")):
            h.update(p.relative_to(ROOT).as_posix().encode() + p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """DIR holding the installed example (pip --target, no index, no build isolation)."""
    src = tmp_path_factory.mktemp("src") / "second-order"
    shutil.copytree(EXAMPLE, src)
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index",
                    "--no-build-isolation", "--target", str(target), str(src)],
                   check=True, capture_output=True, text=True)
    return target


def _cli(args, cwd, pythonpath=None, timeout=900):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(pythonpath or ""),
                                                                     os.environ.get("PYTHONPATH")]))}
    env.pop(models.ENV, None)
    return subprocess.run([sys.executable, "-m", "symoden_bench", *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=timeout)


PRESET = """
[sweep]
description = "the example family beside SymODEN, a few updates"
tasks = ["pendulum-embed"]
models = ["symoden", "second_order"]
seeds = [0]
n_train = [8]
tau = [2]

[train]
epochs = 6

[arch.symoden]
L = [32, 32]
V = [32, 32]
g = [32, 32]

[arch.second_order]
hidden = [32, 32]
"""


def test_an_installed_family_is_listed_trained_reported_and_controlled(site, tmp_path):
    before = _tree_digest()
    listed = _cli(["families"], tmp_path, site)
    assert listed.returncode == 0, listed.stderr
    line = next(x for x in listed.stdout.splitlines() if x.startswith("second_order "))
    assert "installed (symoden-bench-second-order)" in line and "2, 3, 4, 5, 6" in line

    (tmp_path / "mine.toml").write_text(PRESET)
    store = tmp_path / "store"
    ran = _cli(["run", "mine.toml", "--out", store, "--workers", "2", "--threads", "1",
                "--quiet"], tmp_path, site)
    assert ran.returncode == 0, ran.stderr[-2000:]
    runs = sorted(p.name for p in (store / "runs").iterdir())
    assert [r.split(".")[1] for r in runs] == ["second_order", "symoden"]
    report = (store / "report" / "report.md").read_text()
    rows = [x for x in report.splitlines() if x.startswith("|") and "pendulum-embed" in x]
    assert any("second_order" in r for r in rows) and any("symoden" in r for r in rows)
    results = json.loads((store / "report" / "results.json").read_text())
    assert "second_order" in json.dumps(results)

    out = tmp_path / "control"
    cb = _cli(["control-bench", "--scenarios", "pendulum-swingup-u2", "--families",
               "second_order", "--controllers", "mppi-lqr", "--n", "1", "--store", store,
               "--no-video", "--out", out], tmp_path, site)
    assert cb.returncode == 0, cb.stderr[-2000:]
    rows = json.loads((out / "report" / "results.json").read_text())["control_cells"]["cells"]
    assert [(r["family"], r["controller"], r["n"]) for r in rows] == [
        ("second_order", "mppi-lqr", 1)]
    assert "second_order" in rows[0]["model_run"] and rows[0]["model"]["sha256"]

    assert _tree_digest() == before                         # not a line of the package changed
    assert "second_order" not in models.names()             # nor this environment


def test_a_module_class_string_is_a_family_without_installing(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))
    monkeypatch.setenv(models.ENV, "")                      # restored after the test
    assert "second_order" not in models.names()
    model = models.build("second_order.fields:SecondOrder", "cartpole")
    assert model.family == "second_order" and "second_order" in models.names()
    assert models.get("second_order") is type(model)       # announced for this process
    assert models.origin("second_order") == "second_order.fields:SecondOrder"
    with pytest.raises(models.UnsupportedTask, match="its kinematics need the velocities"):
        models.build("second_order", "pendulum-qp")


BROKEN = {
    "fails_to_import": ("import nonexistent_dependency_xyz\n", "Field",
                        "failed to import: ModuleNotFoundError"),
    "not_a_field": ("class Field:\n    family = 'x'\n", "Field", "is not a subclass of"),
    "no_preset": ("from symoden_bench.models.base import VectorField\n"
                  "class Field(VectorField):\n    family = 'nopreset'\n"
                  "    def forward(self, x, u):\n        return x\n", "Field",
                  "does not implement preset"),
    "wrong_shape": ("import torch\nfrom symoden_bench.models.base import VectorField\n"
                    "class Field(VectorField):\n    family = 'wrongshape'\n"
                    "    def __init__(self, geometry):\n        super().__init__(geometry)\n"
                    "        self.w = torch.nn.Parameter(torch.zeros(1))\n"
                    "    @classmethod\n    def preset(cls, task):\n        return {}\n"
                    "    def forward(self, x, u):\n        return x[:, :1] * self.w\n", "Field",
                    r"returned \(2, 1\), expected \(B, obs_dim\) = \(2, 5\)"),
}


@pytest.mark.parametrize("module", BROKEN)
def test_a_broken_family_fails_in_one_line_naming_it(module, tmp_path):
    body, cls, needle = BROKEN[module]
    (tmp_path / f"{module}.py").write_text(body)
    r = _cli(["train", "--task", "cartpole", "--model", f"{module}:{cls}", "--epochs", "1",
              "--out", tmp_path / "run"], tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"error: model family '{module}:{cls}'") or \
        lines[0].startswith("error: model family 'wrongshape' on cartpole"), lines[0]
    assert re.search(needle, lines[0]), lines[0]
    assert not (tmp_path / "run").exists()
