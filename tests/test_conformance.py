"""Every registered model family on every task it supports: shapes, finiteness, a training step,
save and load. A new family added to the registry is checked here the day it is added."""

import numpy as np
import pytest
import torch

from symoden_bench import data, models, tasks
from symoden_bench.models.base import UnsupportedTask
from symoden_bench.train import TrainConfig, loss_fn, training_batches

PAIRS = [(f, t) for f in models.names() for t in tasks.names() if models.supports(f, tasks.get(t))]


def test_support_matrix():
    unsupported = {(f, t) for f in models.names() for t in tasks.names()} - set(PAIRS)
    assert ("geometric", "pendulum-qp") in unsupported           # needs embedded angles
    assert all(("hnn", t) in unsupported for t in tasks.names() if t != "pendulum-qp")
    assert all((f, t) in PAIRS for f in ("symoden", "unstructured", "naive") for t in tasks.names())
    with pytest.raises(UnsupportedTask, match="'geometric' needs embed observations"):
        models.build("geometric", tasks.get("pendulum-qp"))
    assert all((f, "pendulum-qp") in unsupported for f in ("lnn", "delan"))   # need velocities
    assert all((f, t) in PAIRS for f in ("lnn", "delan") for t in tasks.names() if t != "pendulum-qp")
    assert all(("dissipative", t) in PAIRS for t in tasks.names())
    with pytest.raises(models.FamilyError, match="known families: symoden, unstructured, naive"):
        models.get("nosuchfamily")


@pytest.mark.parametrize("family, name", PAIRS)
def test_family_conforms(family, name, tmp_path):
    _conforms(family, name, tmp_path)


_NEW_FAMILY = """
import torch
from symoden_bench.models.base import VectorField
from symoden_bench.models.layers import MLP

class Linear(VectorField):
    family = "linear"

    def __init__(self, geometry, hidden=(8,)):
        super().__init__(geometry, hidden=tuple(hidden))
        self.net = MLP(geometry.obs_dim + geometry.nu, tuple(hidden), geometry.obs_dim)

    @classmethod
    def preset(cls, task):
        return {"hidden": (8,)}

    def forward(self, x, u):
        return self.net(torch.cat([x, u], dim=-1))
"""


def test_a_family_added_as_documented_trains_saves_and_loads(tmp_path, monkeypatch):
    """docs/models.md's steps: a VectorField subclass in a module of its own, added to
    ``FAMILIES`` as "module:Class", is built, trained a step, saved and loaded like ours."""
    (tmp_path / "my_family.py").write_text(_NEW_FAMILY)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(models.FAMILIES, "linear", "my_family:Linear")
    assert "linear" in models.names() and models.supports("linear", tasks.get("cartpole"))
    _conforms("linear", "cartpole", tmp_path)


def _conforms(family, name, tmp_path):
    task = tasks.get(name)
    torch.manual_seed(0)
    model = models.build(family, task)
    assert model.family == family and model.n_params > 0
    ds = data.load(task, n_train=16)
    config = TrainConfig(task=name, model=family, n_train=16).resolved()
    x0, target, u, _ = (torch.as_tensor(a).float() for a in training_batches(config, ds))
    idx = torch.arange(0, len(x0), max(1, len(x0) // 48))
    out = model(x0[idx], u[idx])
    assert out.shape == (len(idx), task.obs_dim) and torch.isfinite(out).all()

    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = [p.detach().clone() for p in model.parameters()]
    loss = loss_fn(model, x0[idx], target[idx], u[idx], task.dt, "rk4", type(model).fits)
    assert torch.isfinite(loss)
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert any(not torch.equal(a, b) for a, b in zip(before, model.parameters()))

    models.save(model, tmp_path / "m.pt")
    models.save(model, tmp_path / ".m-x1y2.pt")      # as written atomically: same weights, bytes
    assert (tmp_path / ".m-x1y2.pt").read_bytes() == (tmp_path / "m.pt").read_bytes()
    ckpt = torch.load(tmp_path / "m.pt", weights_only=True)
    assert ckpt["spec"]["family"] == family
    again = models.load(tmp_path / "m.pt")
    torch.testing.assert_close(again(x0[idx], u[idx]), model(x0[idx], u[idx]))
    if "H" in type(model).exposes:
        assert model.hamiltonian(x0[idx]).shape == (len(idx),)
    if {"M_inv", "V", "g"} <= type(model).exposes:
        y = x0[idx][:, :model.geometry.dy]
        assert model.potential(y).shape == (len(idx),)
        assert model.input_matrix(y).shape == (len(idx), model.geometry.dof, task.nu)
    assert np.isfinite(model.n_params)
