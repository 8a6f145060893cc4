"""Training and evaluation: learning measurably happens for every family, the metrics are zero
for the true model, runs are stored whole, bad configs fail before work, divergence stops."""

import dataclasses
import json
import os

import numpy as np
import pytest
import torch

from symoden_bench import data, metrics, models, tasks
from symoden_bench.cli import main
from symoden_bench.models.layers import MLP
from symoden_bench.train import Diverged, TrainConfig, load_run, train
from tests.truth import true_symoden

# Learning on a small pendulum set (16 initial conditions, full-batch Adam at lr 3e-3, narrow
# networks so that the test takes seconds): the trained model's test error must be at most
# 1 / FACTOR of the untrained one's (same seed, same architecture). Measured on this machine:
# symoden 289 -> 0.06, geometric 297 -> 10.8, naive 289 -> 47 (150 epochs), hnn 521 -> 116,
# unstructured 292 -> 96 on embedded data and 521 -> 129 on (q, p) data (100 epochs).
SMALL = {"symoden": {"L": (32, 32), "V": (32, 32), "g": (32, 32)},
         "unstructured": {"H": (64, 64), "L": (32, 32), "g": (32, 32)},
         "geometric": {"L": (32, 32), "hidden": (64, 64)}, "naive": {"hidden": (64, 64)},
         "hnn": {"hidden": (64, 64)}}
LEARNING = [("symoden", "pendulum-embed", 100, 20.0), ("unstructured", "pendulum-qp", 100, 2.5),
            ("unstructured", "pendulum-embed", 100, 2.0), ("geometric", "pendulum-embed", 100, 10.0),
            ("naive", "pendulum-embed", 150, 3.0), ("hnn", "pendulum-qp", 150, 3.0)]


@pytest.mark.parametrize("family, name, epochs, factor", LEARNING)
def test_learning_happens(family, name, epochs, factor, tmp_path):
    task = tasks.get(name)
    ds = data.load(task, n_train=16)
    config = TrainConfig(task=name, model=family, n_train=16, epochs=epochs, batch="full",
                         lr=3e-3, arch=SMALL[family])
    torch.manual_seed(config.seed)
    untrained = models.build(family, task, **SMALL[family])
    before = metrics.split_error(untrained, ds.test, task.dt)[0]["mean"]
    run = train(config, tmp_path, progress=False, dataset=ds)
    after = metrics.split_error(run.model, ds.test, task.dt)[0]["mean"]
    assert after < before / factor, (before, after)
    assert run.history["loss"][-1] < run.history["loss"][0]


def test_metrics_of_the_true_model_are_zero():
    """The analytic model through the whole evaluation: errors at RK4's level (one step per dt
    against MuJoCo's four), beta = 1, learned functions equal to the truth."""
    task = tasks.get("pendulum-embed")
    ds = data.load(task, n_train=16)
    m = metrics.evaluate(true_symoden(task), ds)
    for key in ("train", "test"):                 # 20 points: measured ~1e-6
        assert m[key]["mean"] < 1e-4, key
    for key in ("prediction", "prediction_unseen"):   # 40 points: measured 1.6e-4
        assert m[key]["mean"] < 1e-3, key
    assert m["controls_unseen"]["constant_5"]["mean"] < 1e-3      # measured 2.8e-4
    assert m["energy_drift_unforced"]["max"] < 1e-2        # measured 2.5e-3: one RK4 step per dt
    L = m["learned"]
    assert L["beta"] == pytest.approx(1.0, abs=1e-12)
    assert max(L["M_inv_rel_error"], L["V_rel_error"], L["g_rel_error"]) < 1e-12
    untrained = metrics.evaluate(models.build("symoden", task).double(), ds)
    assert untrained["test"]["mean"] > 1.0


def test_beta_recovers_a_rescaled_hamiltonian():
    """H and H / beta give the same q dynamics; the fit finds the scale back."""
    task = tasks.get("pendulum-embed")
    model = true_symoden(task)
    M, V, g = model.M_inv_net.fn, model.V_net.fn, model.g_net.fn
    model.M_inv_net.fn = lambda y: 0.357 * M(y)
    model.V_net.fn = lambda y: V(y) / 0.357 + 2.0
    model.g_net.fn = lambda y: g(y) / 0.357
    L = metrics.learned_functions(model, task)
    assert L["beta"] == pytest.approx(0.357, rel=1e-12)
    assert L["V_rel_error"] < 1e-12 and L["g_rel_error"] < 1e-12


def test_run_folder_and_cli_evaluate(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--task", "pendulum-embed", "--model", "symoden", "--epochs", "2",
                 "--n-train", "16", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "2 epochs = 10 Adam updates (batch: group)" in printed and "prediction" in printed
    meta = json.loads((out / "config.json").read_text())
    assert meta["updates"] == 10 and meta["config"]["lr"] == 1e-3
    assert meta["dataset"]["dataset"] == "pendulum-embed-v1"
    assert json.loads((out / "status.json").read_text())["status"] == "finished"
    assert len(json.loads((out / "history.json").read_text())["loss"]) == 2
    torch.load(out / "model.pt", weights_only=True)
    assert not (out / "checkpoint.pt").exists()
    m = json.loads((out / "metrics.json").read_text())
    for key in ("train", "test", "prediction"):
        assert set(m[key]) >= {"mean", "std"} and np.isfinite(m[key]["mean"])
    png = (out / "evaluation.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert main(["evaluate", str(out)]) == 0
    assert load_run(out).config.epochs == 2


def test_budget_in_updates():
    assert TrainConfig(task="pendulum-embed", epochs=1000).updates == 5000    # the paper's
    assert TrainConfig(task="cartpole-fa", epochs=1000).updates == 9000
    assert TrainConfig(task="pendulum-embed", epochs=10, batch="full").updates == 10
    assert TrainConfig(task="pendulum-embed", epochs=10, batch=1000).updates == 60  # 5440 windows


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(tau=20), ValueError, r"tau = 20 needs trajectories longer.*tau <= 19"),
    (dict(model="geometric", task="pendulum-qp"), ValueError, "needs embed observations"),
    (dict(model="mlp"), ValueError, "unknown model family 'mlp'"),
    (dict(model="nosuchmodule:Field"), ValueError, r"'nosuchmodule:Field'.*failed to import"),
    (dict(task="pendulum"), KeyError, "unknown task"),
    (dict(lr=2.0), ValueError, r"lr must be in \(0, 1\)"),
    (dict(epochs=0), ValueError, "epochs must be an integer >= 1"),
    (dict(batch="half"), ValueError, "batch must be 'group', 'full' or a positive size"),
    (dict(dtype="float16"), ValueError, "dtype must be one of float32, float64, bfloat16"),
    (dict(compile="yes"), ValueError, "compile must be true or false"),
])
def test_bad_config_fails_before_work(kwargs, error, match, tmp_path):
    with pytest.raises(error, match=match):
        train(TrainConfig(**kwargs), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def test_a_dataset_that_is_not_the_configs_is_refused(tmp_path):
    ds = data.load("pendulum-embed", n_train=16)
    with pytest.raises(ValueError, match="is not the config's"):
        train(TrainConfig(task="pendulum-embed", n_train=64), tmp_path / "run", dataset=ds)
    assert not (tmp_path / "run").exists()


def test_divergence_stops_and_is_recorded(tmp_path, monkeypatch):
    import symoden_bench.train as T
    calls = {"n": 0}
    real = T.loss_fn

    def poisoned(*a, **k):
        calls["n"] += 1
        loss = real(*a, **k)
        return loss * float("nan") if calls["n"] == 8 else loss      # epoch 2, third update
    monkeypatch.setattr(T, "loss_fn", poisoned)
    with pytest.raises(Diverged, match="loss became nan in epoch 2"):
        train(TrainConfig(task="pendulum-embed", n_train=16, epochs=5), tmp_path, progress=False)
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["status"] == "diverged" and status["epoch"] == 2
    assert np.isfinite(status["last_finite_loss"])
    assert not (tmp_path / "model.pt").exists()
    with pytest.raises(ValueError, match="no finished model"):
        load_run(tmp_path)


def test_cosine_schedule_and_early_stop(tmp_path):
    """The cosine schedule ends at lr / 100 after the run's updates; on_epoch can end a run early,
    and the run is then stored whole, saying where it stopped."""
    config = TrainConfig(task="pendulum-embed", model="symoden", n_train=4, epochs=3,
                         schedule="cosine", lr=1e-3, arch=SMALL["symoden"])
    seen = []
    run = train(config, tmp_path / "a", progress=False,
                on_epoch=lambda e, m, h: seen.append(e) and False)
    assert seen == [1, 2, 3] and run.history["epoch"] == [1, 2, 3]
    lr = run.history["lr"]              # after each epoch of 5 updates, of 15 in all
    assert lr[0] == pytest.approx(1e-5 + (1e-3 - 1e-5) * (1 + np.cos(np.pi * 5 / 15)) / 2)
    assert lr[-1] == pytest.approx(1e-5) and lr[0] > lr[1] > lr[2]
    const = train(dataclasses.replace(config, schedule="constant"), tmp_path / "c",
                  progress=False)
    assert const.history["lr"] == [1e-3] * 3
    stop = train(config, tmp_path / "b", progress=False, on_epoch=lambda e, m, h: e == 2)
    status = json.loads((tmp_path / "b" / "status.json").read_text())
    assert stop.history["epoch"] == [1, 2] and status["stopped_early"] == 2
    assert (tmp_path / "b" / "model.pt").exists()
    with pytest.raises(ValueError, match="schedule must be one of"):
        TrainConfig(task="pendulum-embed", schedule="linear").resolved()


def test_an_interrupted_run_resumes_exactly(tmp_path):
    """Killed after epoch 15 (checkpoint at 10), resumed: the same weights and history as the
    run that was never interrupted, to the last bit."""
    config = TrainConfig(task="pendulum-embed", model="symoden", n_train=4, epochs=20,
                         schedule="cosine", arch=SMALL["symoden"])
    whole = train(config, tmp_path / "whole", progress=False)

    def crash(epoch, model, history):
        if epoch == 15:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        train(config, tmp_path / "cut", progress=False, on_epoch=crash)
    assert not (tmp_path / "cut" / "model.pt").exists()
    again = train(config, tmp_path / "cut", progress=False, resume=True)
    meta = json.loads((tmp_path / "cut" / "config.json").read_text())
    assert meta["resumed_at_epoch"] == 10
    assert again.history["loss"] == whole.history["loss"]
    assert again.history["lr"] == whole.history["lr"]
    for a, b in zip(whole.model.state_dict().values(), again.model.state_dict().values()):
        assert torch.equal(a, b)
    # a checkpoint of another config is not used
    other = dataclasses.replace(config, lr=2e-3)
    with pytest.raises(KeyboardInterrupt):
        train(config, tmp_path / "x", progress=False, on_epoch=crash)
    with pytest.warns(UserWarning, match=r"of another run \(it differs in lr\): training starts"):
        fresh = train(other, tmp_path / "x", progress=False, resume=True)
    assert "resumed_at_epoch" not in json.loads((tmp_path / "x" / "config.json").read_text())
    assert len(fresh.history["epoch"]) == 20


def test_results_are_readable_by_others(tmp_path):
    """Atomic writes go through private temporary files; what they publish has the usual
    permissions (here: umask 022 -> 0644), not mkstemp's 0600."""
    import os
    import stat
    old = os.umask(0o022)
    try:
        train(TrainConfig(task="pendulum-embed", model="naive", n_train=4, epochs=1,
                          arch=SMALL["naive"]), tmp_path, progress=False)
    finally:
        os.umask(old)
    for name in ("config.json", "history.json", "status.json", "model.pt"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name


def test_compile_without_a_cpp_compiler_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("CXX", "no-such-c++-compiler")
    with pytest.raises(ValueError, match="needs a C.. compiler.*apt-get install -y g"):
        train(TrainConfig(compile=True), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def test_mixed_precision_trains_like_float32(tmp_path):
    """dtype = "bfloat16" (the hidden layers' products in bfloat16, all else float32): the loss
    follows float32's within bfloat16's precision, is not float32's to the bit (the low
    precision is really used), learns, and the stored model computes in float32 again."""
    config = TrainConfig(task="pendulum-embed", model="symoden", n_train=8, epochs=20,
                         batch="full", lr=3e-3, arch=SMALL["symoden"])
    f32 = train(config, tmp_path / "f32", progress=False)
    bf16 = train(dataclasses.replace(config, dtype="bfloat16"), tmp_path / "bf16",
                 progress=False)
    a, b = np.array(f32.history["loss"]), np.array(bf16.history["loss"])
    assert not np.array_equal(a, b)
    np.testing.assert_allclose(b, a, rtol=0.05)
    assert b[-1] < b[0] / 2
    assert all(m.compute_dtype is None for m in bf16.model.modules() if isinstance(m, MLP))


def test_compiled_training_is_eager_training(tmp_path):
    """compile = true runs the same function through torch.compile: the same losses to float32
    round-off (fused kernels sum in another order)."""
    config = TrainConfig(task="pendulum-embed", model="symoden", n_train=4, epochs=2,
                         arch=SMALL["symoden"])
    eager = train(config, tmp_path / "eager", progress=False)
    compiled = train(dataclasses.replace(config, compile=True), tmp_path / "compiled",
                     progress=False)
    np.testing.assert_allclose(compiled.history["loss"], eager.history["loss"], rtol=1e-5)
    assert json.loads((tmp_path / "compiled" / "config.json").read_text())["config"]["compile"]


def test_subnormal_floats_are_flushed_on_every_thread():
    """Importing the model code flushes subnormal floats to zero, on torch's worker threads too
    (a parallel product over 2 threads of subnormals gives exact zeros): left alone, they made
    late-training updates 4x slower."""
    import subprocess
    import sys
    code = ("import torch, symoden_bench.models\n"
            "x = torch.full((4_000_000,), 1e-39)\n"
            "assert torch.get_num_threads() == 2\n"
            "print(int(((x * 1.5) != 0).sum()), int(((x[:10] * 1.5) != 0).sum()))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "2"}, check=True)
    assert out.stdout.split() == ["0", "0"]
