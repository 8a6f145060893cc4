"""Conditions, the task variants of the stress benchmark: joint damping in MJCF variants built
from the same files, whose energy balance and accelerations are MuJoCo's to the integrator's
accuracy; observation noise of the stated size on the training split only, the angles kept on
the circle; versioned ids; the clean tasks' datasets exactly as before."""

import hashlib
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from symoden_bench import data, systems, tasks

ROOT = Path(__file__).resolve().parents[1]
FRICTION = ["pendulum-qp", "pendulum-embed", "cartpole", "acrobot"]


def test_variant_ids_and_names():
    t = tasks.get("cartpole+noise1pct")
    assert t.id == "cartpole+noise1pct-v1" and tasks.get(t.id) == t and t.base.name == "cartpole"
    assert set(tasks.conditions()) == {"noise1pct", "noise5pct", "friction-low", "friction-high"}
    with pytest.raises(KeyError, match="unknown condition 'noise2pct'; known conditions: "):
        tasks.get("cartpole+noise2pct")
    with pytest.raises(KeyError, match="cartpole\\+noise1pct is cartpole\\+noise1pct-v1"):
        tasks.get("cartpole+noise1pct-v7")
    assert "+" not in "".join(tasks.names())                 # the six tasks stay the six


@pytest.mark.parametrize("name", ["pendulum-embed", "cartpole", "acrobot"])
def test_clean_tasks_keep_their_datasets(name):
    """A clean task's spec has no condition, so its datasets' keys are the committed stores'."""
    committed = next((ROOT / "docs" / "results" / "paper" / "runs").glob(f"{name}.symoden.*"))
    key = json.loads((committed / "metrics.json").read_text())["dataset"]["key"]
    assert data.cache_key(name, 64, 0) == key
    assert "condition" not in tasks.get(name).spec()


@pytest.mark.parametrize("name", FRICTION)
def test_the_damped_variant_is_built_from_the_unchanged_file(name):
    task = tasks.get(f"{name}+friction-high")
    path = task.base.sys.xml_path
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    s = task.sys
    assert s.xml_path == path and hashlib.sha256(path.read_bytes()).hexdigest() == before
    M0 = task.base.sys.mass_matrix(np.zeros((1, s.nq)))[0]
    np.testing.assert_allclose(s.model.dof_damping, 0.5 * np.diag(M0), rtol=1e-15)
    assert not task.base.sys.damping.any() and not task.base.sys.model.dof_damping.any()


@pytest.mark.parametrize("name", ["pendulum", "cartpole", "acrobot", "cartpole-fa", "acrobot-fa"])
def test_damped_accelerations_are_mujocos(name, rng):
    s = systems.load(name, damping=tuple(rng.uniform(0.1, 2.0, systems.load(name).nq)))
    m, d = s.model, mujoco.MjData(s.model)
    for _ in range(20):
        q, v = rng.uniform(-3, 3, (2, s.nq))
        u = rng.uniform(-3, 3, s.nu)
        d.qpos[:], d.qvel[:], d.ctrl[:] = q, v, u
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(s.acceleration(q[None], v[None], u[None])[0], d.qacc,
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.friction(v[None])[0], -d.qfrc_passive, rtol=0, atol=1e-14)


@pytest.mark.parametrize("name", FRICTION)
def test_along_damped_trajectories_energy_falls_at_the_damping_power(name, rng):
    """E(T) - E(0) = integral of (v^T g u - v^T D v) dt along MuJoCo's damped RK4 trajectories,
    the power integrated by Simpson's rule over every MJCF timestep: both fourth order."""
    task = tasks.get(f"{name}+friction-high")
    s = task.sys
    q0, v0 = task.sample_initial(rng, 16)
    u = rng.uniform(-2, 2, (16, s.nu))
    steps = 400                                      # 2 s at the pendulum's 0.005 s timestep
    q, v = s.simulate(q0, v0, u, steps=steps)
    E = s.energy(q, v)
    g = s.input_matrix(q)
    power = (v * (g @ u[:, None, :, None])[..., 0]).sum(-1) - (v * s.friction(v)).sum(-1)
    h = s.timestep
    integral = h / 3 * (power[:, 0] + power[:, -1] + 4 * power[:, 1:-1:2].sum(1)
                        + 2 * power[:, 2:-1:2].sum(1))
    change = E[:, -1] - E[:, 0]
    lost = h * (v * s.friction(v)).sum(-1).sum(1)
    assert lost.min() > 1e-2                            # the damping matters here
    np.testing.assert_allclose(change, integral, rtol=0, atol=1e-6 * (1 + np.abs(E).max()))


@pytest.mark.parametrize("name", ["pendulum-qp", "pendulum-embed", "cartpole", "acrobot"])
@pytest.mark.parametrize("condition, level", [("noise1pct", 0.01), ("noise5pct", 0.05)])
def test_noise_is_of_the_stated_size_on_the_training_split_only(name, condition, level):
    task = tasks.get(f"{name}+{condition}")
    noisy, clean = data.generate(task, n_train=32), data.generate(name, n_train=32)
    for split in ("test", "prediction"):                 # the targets stay exact
        assert np.array_equal(getattr(noisy, split).x, getattr(clean, split).x)
    assert np.array_equal(noisy.train.q, clean.train.q) and np.array_equal(noisy.train.u,
                                                                             clean.train.u)
    if task.observation == "qp":
        z_clean, z_noisy = clean.train.x, noisy.train.x
    else:
        qn, vn = task.unobserve(noisy.train.x)
        qc, vc = task.unobserve(clean.train.x)
        z_clean, z_noisy = np.concatenate([qc, vc], -1), np.concatenate([qn, vn], -1)
        G = task.sys
        n, m = len(G.translational), len(G.angles)
        cos, sin = noisy.train.x[..., n:n + m], noisy.train.x[..., n + m:n + 2 * m]
        np.testing.assert_allclose(cos ** 2 + sin ** 2, 1.0, rtol=0, atol=1e-12)
    residual = z_noisy - z_clean
    for i in tasks.get(name).sys.angles if task.observation != "qp" else ():
        residual[..., i] = np.pi - (np.pi - residual[..., i]) % (2 * np.pi)
    wrapped = z_clean.copy()
    for i in tasks.get(name).sys.angles if task.observation != "qp" else ():
        wrapped[..., i] = np.pi - (np.pi - wrapped[..., i]) % (2 * np.pi)
    expected = level * wrapped.reshape(-1, wrapped.shape[-1]).std(0)
    got = residual.reshape(-1, residual.shape[-1]).std(0)
    n_samples = residual[..., 0].size                    # 32 ICs x 5 controls x 20 points
    np.testing.assert_allclose(got, expected, rtol=5 / np.sqrt(2 * n_samples))   # ~5 sigma
    assert np.all(np.abs(residual.reshape(-1, residual.shape[-1]).mean(0))
                  < 5 * expected / np.sqrt(n_samples))


def test_a_damped_tasks_every_split_is_of_the_damped_system():
    noisy = data.generate("cartpole+friction-low", n_train=8)
    clean = data.generate("cartpole", n_train=8)
    assert not np.array_equal(noisy.test.x, clean.test.x)
    np.testing.assert_array_equal(noisy.test.x[:, 0], clean.test.x[:, 0])   # same starts
    E = tasks.get("cartpole+friction-low").energy(noisy.prediction.x)      # unforced
    assert np.all(np.diff(E, axis=1) < 1e-9)             # it only loses energy


# --- the stress report: best family per condition, orderings, Kendall's tau ----------------------

def _rec(task, family, seed, test, prediction=None):
    return {"task": task, "family": family, "seed": seed, "status": "finished",
            "test_mean": test, "prediction_mean": test if prediction is None else prediction}


def test_kendall_tau_counts_concordant_and_discordant_pairs():
    from itertools import combinations

    from symoden_bench import stress
    rng = np.random.default_rng(0)
    names = list("abcdefg")
    for _ in range(20):
        a, b = list(rng.permutation(names)), list(rng.permutation(names))
        pairs = list(combinations(names, 2))
        sign = [np.sign((a.index(x) - a.index(y)) * (b.index(x) - b.index(y))) for x, y in pairs]
        assert stress.kendall_tau(a, b) == pytest.approx(sum(sign) / len(pairs), abs=1e-12)
    assert stress.kendall_tau(["a", "b"], ["b", "a"]) == pytest.approx(-1.0)
    assert stress.kendall_tau(["a", "b"], ["a"]) is None


def test_a_lead_is_clear_only_when_the_seeds_do_not_overlap():
    from symoden_bench import stress
    records = [_rec("cartpole", "symoden", k, v) for k, v in enumerate((1.0, 2.0, 1.5))]
    records += [_rec("cartpole", "naive", k, v) for k, v in enumerate((3.0, 4.0, 3.5))]
    records += [_rec("cartpole+noise5pct", "symoden", k, v) for k, v in enumerate((1.0, 3.0))]
    records += [_rec("cartpole+noise5pct", "naive", k, v) for k, v in enumerate((2.5, 4.0))]
    best = {(b["condition"], b["task"]): b for b in stress.best_table(stress.spread(records))}
    clean, noisy = best["clean", "cartpole"], best["noise5pct", "cartpole"]
    assert (clean["best"], clean["runner_up"], clean["clear"]) == ("symoden", "naive", True)
    assert clean["best_mean"] == pytest.approx(1.5) and clean["best_range"] == [1.0, 2.0]
    assert (noisy["best"], noisy["clear"]) == ("symoden", False)    # 3.0 > 2.5: within spread
    # the clean ordering against a reference store's seed-0 runs: reversed, tau = -1
    order, = stress.orderings(stress.spread(records), [_rec("cartpole", "symoden", 0, 9.0),
                                                       _rec("cartpole", "naive", 0, 1.0)])
    assert order["stress"] == ["symoden", "naive"] and order["paper_settings"] == ["naive",
                                                                                  "symoden"]
    assert order["kendall_tau"] == pytest.approx(-1.0)


def test_a_store_with_conditions_reports_them(tmp_path):
    from symoden_bench import report, runner, sweep
    preset = sweep.load("smoke", ['sweep.tasks=["pendulum-qp", "pendulum-qp+noise5pct"]',
                                  'sweep.models=["naive", "symoden"]', "sweep.seeds=[0, 1]",
                                  "train.epochs=2"])
    out = tmp_path / "store"
    assert runner.run_sweep(preset, out, workers=2, threads=1, progress=False).complete
    folder = report.write(out)
    md = (folder / "report.md").read_text()
    assert "## Conditions: noise and friction, with seeds" in md
    assert "| noise5pct | pendulum-qp |" in md and "Kendall's tau" in md
    assert (folder / "figures" / "conditions.png").stat().st_size > 10_000
    got = json.loads((folder / "results.json").read_text())["conditions"]
    assert {(x["condition"], x["family"], x["seeds"]) for x in got["spread"]
            if x["split"] == "test"} == {(c, f, 2) for c in ("clean", "noise5pct")
                                         for f in ("naive", "symoden")}
