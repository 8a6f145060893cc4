"""Scoring a model that is not ours: the true physics as a plain torch callable scores near zero
(RK4 at dt against MuJoCo's RK4 at dt / 4), the dataset's own trajectories score exactly zero,
bad prediction files are refused with the reason, and external scores join a results store."""

import json

import numpy as np
import pytest
import torch

from symoden_bench import cli, data, report, score, tasks
from symoden_bench.store import open_store


def _true_field(task):
    """dx/dt of task's observation from the analytic mechanics, as a plain function."""
    s = task.sys

    def f(x, u):
        q, v = (torch.as_tensor(a) for a in task.unobserve(x.detach().numpy()))
        a = s.acceleration(q, v, u)
        r, phi = list(s.translational), list(s.angles)
        return torch.cat([v[:, r], -torch.sin(q[:, phi]) * v[:, phi],
                          torch.cos(q[:, phi]) * v[:, phi], a], -1)
    return f


def test_the_true_physics_scores_near_zero():
    task = tasks.get("cartpole")
    m = score.score_model(_true_field(task), task, n_train=8)
    assert m["train"]["mean"] < 1e-8 and m["test"]["mean"] < 1e-8      # RK4 dt vs dt / 4
    assert m["prediction"]["mean"] < 1e-7
    assert m["energy_drift_unforced"]["max"] < 1e-4        # J, RK4 at dt over 40 steps
    assert "learned" not in m                                         # exposes nothing


def test_predictions_file_scores_and_refuses_bad_files(tmp_path):
    ds = data.load("pendulum-embed", 8)
    exact = {k: s.x for k, s in ds.splits().items()}
    path = score.write_predictions(tmp_path / "p.npz", exact)
    m = score.score_predictions(path, "pendulum-embed", n_train=8)
    assert m["train"]["mean"] == m["test"]["mean"] == m["prediction"]["mean"] == 0.0
    off = {**exact, "test": exact["test"] + 0.1}
    m = score.score_predictions(off, "pendulum-embed", n_train=8)
    # 20 points, 3 dimensions, 0.1 each: 0.6 per trajectory
    assert m["test"]["mean"] == pytest.approx(20 * 3 * 0.01)
    with pytest.raises(ValueError, match="test split must have shape"):
        score.score_predictions({**exact, "test": exact["test"][:, :5]}, "pendulum-embed", 8)
    np.savez(tmp_path / "partial.npz", train=exact["train"])
    with pytest.raises(ValueError, match="missing array"):
        score.score_predictions(tmp_path / "partial.npz", "pendulum-embed", 8)
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        score.score_predictions(tmp_path / "junk.npz", "pendulum-embed", 8)


def test_external_predictions_join_the_report(tmp_path):
    ds = data.load("pendulum-embed", 64)
    preds = {k: s.x + 0.01 for k, s in ds.splits().items()}
    path = score.write_predictions(tmp_path / "mine.npz", preds)
    store = tmp_path / "store"
    assert cli.main(["score", "--task", "pendulum-embed", "--predictions", str(path),
                     "--name", "mine", "--results", str(store)]) == 0
    open_store(store, create=False)
    out = report.write(store)
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert [r["family"] for r in rows] == ["mine"] and rows[0]["external"]
    assert rows[0]["test_mean"] == pytest.approx(20 * 3 * 1e-4)
    table = (out / "report.md").read_text().split("## The appendix table")[1].split("## ")[0]
    assert "mine ours" in table and "| 0.006 |" in table     # its test cell: 20 x 3 x 1e-4
