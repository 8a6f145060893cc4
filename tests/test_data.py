"""Datasets: the paper's splits and layout, nesting, determinism, physics of the stored
trajectories, and a cache that never serves stale or corrupt data."""

import numpy as np
import pytest

from symoden_bench import data, tasks
from symoden_bench.cli import main


@pytest.fixture(scope="module")
def embed64():
    return data.generate(tasks.get("pendulum-embed"), n_train=64, seed=3)


@pytest.mark.parametrize("name", tasks.names())
def test_layout_shapes_and_ranges(name):
    task = tasks.get(name)
    ds = data.generate(task, n_train=16, seed=1)
    nc = len(task.controls)
    assert ds.name == f"{name}-v1"
    assert ds.train.x.shape == (nc * 16, 20, task.obs_dim)
    assert ds.test.x.shape == (nc * 64, 20, task.obs_dim)
    assert ds.prediction.x.shape == (16, 40, task.obs_dim)
    assert ds.train.u.shape == (nc * 16, task.nu) and ds.train.x.dtype == np.float64
    # control-major: block c holds control c for every initial condition, in order
    for c, u in enumerate(task.controls):
        assert np.all(ds.train.u[ds.train.group(c)] == u)
    np.testing.assert_array_equal(ds.train.x[ds.train.group(2), 0], ds.train.x[:16, 0])
    assert np.all(ds.prediction.u == 0)
    np.testing.assert_array_equal(ds.prediction.x[:, 0], ds.train.x[:16, 0])
    np.testing.assert_allclose(ds.train.t, task.dt * np.arange(20))
    # initial states inside the task's ranges (momenta for task 1)
    q0, v0 = ds.train.q[:16, 0], ds.train.v[:16, 0]
    second = task.sys.momentum(q0, v0) if task.observation == "qp" else v0
    for vals, ranges in ((q0, task.q_range), (second, task.rate_range)):
        lo, hi = np.array(ranges).T
        assert np.all((vals >= lo - 1e-12) & (vals <= hi + 1e-12))
    # observations are the task's map of the stored states
    np.testing.assert_array_equal(ds.train.x, task.observe(ds.train.q, ds.train.v))


def test_training_sets_are_nested_and_test_set_fixed(embed64):
    task = embed64.task
    small = data.generate(task, n_train=16, seed=3)
    for c in range(len(task.controls)):
        np.testing.assert_array_equal(small.train.x[small.train.group(c)],
                                      embed64.train.x[embed64.train.group(c)][:16])
    np.testing.assert_array_equal(small.test.x, embed64.test.x)
    np.testing.assert_array_equal(small.prediction.x, embed64.prediction.x[:16])
    big = data.generate(task, n_train=1500, seed=3)        # beyond the 1024-row stream too
    np.testing.assert_array_equal(big.train.x[:64], embed64.train.x[:64])


def test_same_seed_same_bytes_other_seed_other_data(embed64):
    again = data.generate(embed64.task, n_train=64, seed=3)
    assert again.sha256 == embed64.sha256
    np.testing.assert_array_equal(again.train.x, embed64.train.x)
    other = data.generate(embed64.task, n_train=64, seed=4)
    assert other.sha256 != embed64.sha256 and other.key != embed64.key
    assert not np.allclose(other.test.x, embed64.test.x)


@pytest.mark.parametrize("name", tasks.names())
def test_stored_trajectories_obey_energy_balance(name):
    """Power balance with constant g and u: E(t) - E(0) = u^T g^T (q(t) - q(0)); unforced
    prediction trajectories conserve energy (to the RK4 error of test_systems)."""
    task = tasks.get(name)
    ds = data.generate(task, n_train=16, seed=2)
    s = task.sys
    for split in (ds.train, ds.prediction):
        E = task.energy(split.x)                    # from observations, angles via atan2
        work = np.einsum("bj,bij->bi", split.u @ s._g.T, split.q - split.q[:, :1])
        assert np.abs(E - E[:, :1] - work).max() < 2e-6 * (1 + np.abs(E).max())


def test_windows(embed64):
    w = embed64.train.windows(3)
    assert w.x.shape == (320 * 17, 4, 3) and w.u.shape == (320 * 17, 1)
    np.testing.assert_array_equal(w.x[17 * 5 + 2], embed64.train.x[5, 2:6])
    np.testing.assert_array_equal(w.group, np.repeat(np.arange(5), 64 * 17))
    assert np.all(w.u[:, 0] == np.repeat(embed64.train.u[:, 0], 17))
    with pytest.raises(ValueError, match="tau must be in 1..19"):
        embed64.train.windows(20)


def test_cache_reuses_then_detects_corruption(tmp_path, monkeypatch):
    task = tasks.get("cartpole")
    ds = data.load(task, n_train=16, cache_dir=tmp_path)
    assert ds.path.parent == tmp_path and ds.path.name.startswith("cartpole-v1-n16-s0-")

    def no_generation(*a, **k):
        raise AssertionError("regenerated although cached")
    with monkeypatch.context() as m:
        m.setattr(data, "generate", no_generation)
        again = data.load(task, n_train=16, cache_dir=tmp_path)
    assert again.sha256 == ds.sha256 and again.path == ds.path
    np.testing.assert_array_equal(again.test.x, ds.test.x)

    # flip one stored number without touching the archive's structure: the checksum catches it
    with np.load(ds.path) as z:
        arrays = {k: z[k].copy() for k in z.files}
    arrays["test/x"][3, 4, 1] += 1e-9
    np.savez(ds.path, **arrays)
    with pytest.warns(UserWarning, match="checksum mismatch"):
        fixed = data.load(task, n_train=16, cache_dir=tmp_path)
    assert fixed.sha256 == ds.sha256
    np.testing.assert_array_equal(fixed.test.x, ds.test.x)

    ds.path.write_bytes(ds.path.read_bytes()[:1000])             # truncated
    with pytest.warns(UserWarning, match="unreadable archive"):
        assert data.load(task, n_train=16, cache_dir=tmp_path).sha256 == ds.sha256
    assert [p.name for p in tmp_path.iterdir()] == [ds.path.name]  # no temporary files left


def test_cache_key_covers_what_determines_the_data(tmp_path):
    task = tasks.get("pendulum-embed")
    keys = {data.cache_key(task, 64, 0), data.cache_key(task, 32, 0), data.cache_key(task, 64, 1),
            data.cache_key(tasks.get("pendulum-qp"), 64, 0)}
    assert len(keys) == 4
    import dataclasses
    changed = dataclasses.replace(task, q_range=((-1.0, 1.0),))
    assert data.cache_key(changed, 64, 0) != data.cache_key(task, 64, 0)


def test_cache_errors_name_the_file(tmp_path):
    task = tasks.get("pendulum-qp")
    path = data.cache_path(task, 16, 0, tmp_path)
    path.mkdir(parents=True)                                # a folder where the file should be
    with pytest.raises(data.CacheError, match="cannot read the dataset cache file .*pendulum-qp"):
        data.load(task, n_train=16, cache_dir=tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(data.CacheError, match="cannot write the dataset cache file"):
        data.load(task, n_train=16, cache_dir=blocker / "sub")


@pytest.mark.parametrize("kwargs, match", [(dict(n_train=0), "n_train must be an integer >= 1"),
                                           (dict(seed=-1), "seed must be an integer >= 0"),
                                           (dict(n_train=2.5), "n_train must be an integer")])
def test_bad_sizes(kwargs, match):
    with pytest.raises(ValueError, match=match):
        data.load("pendulum-embed", **kwargs)


def test_task_registry():
    assert tasks.names() == ("pendulum-qp", "pendulum-embed", "cartpole", "acrobot",
                             "cartpole-fa", "acrobot-fa")
    assert tasks.get("acrobot-v1") is tasks.get("acrobot")
    with pytest.raises(KeyError, match="unknown task 'acrobot-v2'; known tasks: pendulum-qp"):
        tasks.get("acrobot-v2")
    assert len(tasks.get("cartpole-fa").controls) == 9 and tasks.get("acrobot").nu == 1
    for name in tasks.names():
        t = tasks.get(name)
        assert t.sys.substeps(t.dt) == 4
        assert t.sys.nq == t.nq and t.sys.nu == t.nu
        assert tasks.get(t) is t                                   # a Task is taken as it is
        assert not any(t.controls[t.zero_control])
    assert tasks.get("cartpole").zero_control == 2 and tasks.get("cartpole-fa").zero_control == 0


def test_cli_data_generates_then_reuses(tmp_path, capsys):
    args = ["data", "--task", "pendulum-embed", "--n-train", "16", "--cache-dir", str(tmp_path),
            "--quiet"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "pendulum-embed-v1" in out and "(80, 20, 3)" in out and "generated" in out
    assert str(tmp_path) in out
    assert main(args) == 0
    assert "read from cache" in capsys.readouterr().out
    assert main(["data", "--task", "pendulum", "--cache-dir", str(tmp_path)]) == 2
    assert "unknown task 'pendulum'" in capsys.readouterr().err


def test_hnn_ablation_tasks():
    """Appendix C's variants: unforced, 45 points (prediction 90), initial (q, p) in HNN's annulus
    (radius 1.3 to 2.3) or in task 1's rectangle; not among the six benchmark tasks."""
    annulus, rectangle = tasks.get("pendulum-qp-annulus"), tasks.get("pendulum-qp-rectangle")
    assert "pendulum-qp-annulus" not in tasks.names()
    assert "pendulum-qp-annulus" in tasks.names(ablations=True)
    ds = data.load(annulus, 25)
    assert ds.train.x.shape == (25, 45, 2) and ds.prediction.x.shape == (25, 90, 2)
    assert not ds.train.u.any()
    r = np.hypot(ds.train.x[:, 0, 0], ds.train.x[:, 0, 1])
    assert r.min() >= 1.3 and r.max() <= 2.3
    # none passes the inverted position: the energy stays below V(pi) = 10 J
    assert annulus.energy(ds.prediction.x).max() < 10
    x0 = data.load(rectangle, 25).train.x[:, 0]
    assert x0.min() >= -np.pi and x0.max() < 2 * np.pi and np.hypot(*x0.T).max() > 2.3
