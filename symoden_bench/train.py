"""Training: a model family on a task's windows through the ODE solver (or, for HNN, on
finite-difference derivatives), Adam, seeded; each run a folder with its exact config, a history
of loss per epoch, a checkpoint and a status.

    >>> from symoden_bench.train import TrainConfig, train
    >>> run = train(TrainConfig(task="pendulum-embed", model="symoden", epochs=1000), "runs/a")

Budget: the paper's public code made one Adam update per control group per epoch (``batch =
"group"``, the default), so 1000 epochs are 5000 updates on tasks 1-4 (9000 on tasks 5, 6), each
over one control group's windows. ``batch = "full"`` makes one update per epoch over every
window, an integer makes shuffled minibatches of that size. `TrainConfig.updates` states the
budget; every run records it. The config and its checks: `symoden_bench.runspec`; the run
folder's marker and files: `symoden_bench.runfolder`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from symoden_bench import data, models, tasks
from symoden_bench.models.layers import set_compute_dtype
from symoden_bench.models.layers import slow_bfloat16  # noqa: F401  (read here before it moved)
from symoden_bench.runfolder import claim_run_folder  # noqa: F401  (read here before it moved)
from symoden_bench.runfolder import mark_run_folder, write_status
from symoden_bench.runspec import TrainConfig
from symoden_bench.solvers import odeint
from symoden_bench._io import atomic_path, read_json, write_json

# the weights' dtype; "bfloat16" is mixed precision: float32 weights, activations, optimizer and
# loss, the hidden layers' matrix products in bfloat16
# (`symoden_bench.models.layers.MLP.compute_dtype`; AMX units run them ~6x faster than float32);
# one for each of `symoden_bench.runspec.DTYPES`
_DTYPES = {"float32": torch.float32, "float64": torch.float64, "bfloat16": torch.float32}


class Diverged(RuntimeError):
    """The loss became NaN or infinite; the run stopped at once."""


@dataclass
class Run:
    """A finished (or diverged) run: its folder, model and per-epoch history."""

    path: Path
    config: TrainConfig
    model: models.VectorField
    history: dict
    status: str


def _save_model(model, path: Path) -> None:
    with atomic_path(path) as tmp:
        models.save(model, tmp)


def training_batches(config: TrainConfig, ds: data.Dataset):
    """The fit's tensors: (x0 (N, obs), targets, u (N, nu), group (N,)). Trajectory families:
    targets (N, tau, obs) the next tau states. Derivative families (HNN): the unforced training
    trajectories' interior points with central-difference derivatives (N, obs)."""
    task = ds.task
    if models.get(config.model).fits == "derivative":
        x = ds.train.x[ds.train.group(task.zero_control)]                    # (n_ic, T, obs)
        deriv = (x[:, 2:] - x[:, :-2]) / (2 * task.dt)
        x0 = x[:, 1:-1].reshape(-1, x.shape[-1])
        return x0, deriv.reshape(-1, x.shape[-1]), np.zeros((len(x0), task.nu)), \
            np.zeros(len(x0), dtype=int)
    w = ds.train.windows(config.tau)
    return w.x[:, 0], w.x[:, 1:], w.u, w.group


def loss_fn(model, x0, target, u, dt, solver, fits):
    """Mean squared error of the predicted next tau states (or derivatives, for HNN)."""
    if fits == "derivative":
        return (model(x0, u) - target).pow(2).mean()
    tau = target.shape[1]
    t = torch.arange(tau + 1, dtype=x0.dtype, device=x0.device) * dt
    pred = odeint(lambda t, x: model(x, u), x0, t, method=solver)       # (tau + 1, N, obs)
    return (pred[1:].transpose(0, 1) - target).pow(2).mean()


def group_update(task_name: str, family: str = "symoden", precision: str = "float32",
                 group: int | None = None, n_train: int = 64, dtype=torch.float32,
                 seed: int = 0):
    """One Adam update of a fresh model (``seed``, the paper's widths and per-task lr and weight
    decay) over one control group's windows (default: group 1, the first forced one; HNN: its
    derivative points), as `train` makes its updates; for benchmarks and profiling. Returns
    (update, model, (x0, target, u), task); ``update()`` returns the loss before the step.
    ``precision="bfloat16"``: mixed precision (`symoden_bench.models.layers.set_compute_dtype`)."""
    task = tasks.get(task_name)
    config = TrainConfig(task=task.name, model=family, n_train=n_train).resolved()
    ds = data.load(task, n_train=n_train)
    torch.manual_seed(seed)
    model = models.build(family, task).to(dtype)
    set_compute_dtype(model, torch.bfloat16 if precision == "bfloat16" else None)
    x0, target, u, g = (torch.as_tensor(a) for a in training_batches(config, ds))
    fits = type(model).fits
    if group is None:
        group = 0 if fits == "derivative" else 1
    idx = torch.nonzero(g == group).squeeze(-1)
    if len(idx) == 0:
        raise ValueError(f"{task.name} has no control group {group} (groups 0.."
                         f"{int(g.max())})")
    x0, target, u = (a[idx].to(dtype) for a in (x0, target, u))
    opt = torch.optim.Adam(model.parameters(), lr=config.lr,
                           weight_decay=config.weight_decay)

    def update():
        loss = loss_fn(model, x0, target, u, task.dt, config.solver, fits)
        opt.zero_grad()
        loss.backward()
        opt.step()
        return loss.detach()
    return update, model, (x0, target, u), task


def train(config: TrainConfig, out_dir, *, progress: bool = True, dataset=None,
          save_every: int = 10, on_epoch=None, resume: bool = False) -> Run:
    """Train one model and store the run in ``out_dir``: config.json, history.json, model.pt,
    status.json (``finished`` or ``diverged`` with the epoch and last finite loss). Every
    ``save_every`` epochs the history and a partial ``checkpoint.pt`` are written (atomically),
    so a long run shows its progress; ``model.pt`` appears only when the run finished. Raises
    `Diverged` after recording a diverged run. ``on_epoch(epoch, model, history)``, if given, is
    called after every epoch; a true return value ends the run there (``stopped_early`` in its
    status). ``resume``: continue from ``checkpoint.pt`` when the folder holds one of this
    config (weights, optimizer, schedule, batch-order generator and history: the continued run
    is the uninterrupted one; wall times count the time of both parts). Subnormal floats are
    flushed to zero (`torch.set_flush_denormal`, set when `symoden_bench.models.layers` is
    imported): late in training they made CPU updates 4x slower."""
    c = config.resolved()
    task = tasks.get(c.task)
    if dataset is not None and (dataset.task.name, dataset.n_train, dataset.seed) != (
            c.task, c.n_train, c.data_seed):
        raise ValueError(f"the dataset given ({dataset.name}, n_train {dataset.n_train}, seed "
                         f"{dataset.seed}) is not the config's ({task.id}, n_train {c.n_train}, "
                         f"seed {c.data_seed})")
    out = Path(out_dir)
    mark_run_folder(out)
    ds = dataset or data.load(task, c.n_train, c.data_seed)
    torch.set_flush_denormal(True)     # again for this thread: see symoden_bench.models.layers
    dtype, device = _DTYPES[c.dtype], torch.device(c.device)
    torch.manual_seed(c.seed)
    model = models.build(c.model, task, **c.arch).to(device=device, dtype=dtype)
    fits = type(model).fits
    x0, target, u, group = (torch.as_tensor(a, device=device) for a in training_batches(c, ds))
    x0, target, u = (a.to(dtype) for a in (x0, target, u))
    opt = torch.optim.Adam(model.parameters(), lr=c.lr, weight_decay=c.weight_decay)
    sched = None
    if c.schedule == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=c.updates,
                                                           eta_min=c.lr / 100)
    gen = torch.Generator().manual_seed(c.seed)
    meta = {"config": dataclasses.asdict(c), "updates": c.updates,
            "updates_per_epoch": c.updates_per_epoch(), "n_params": model.n_params,
            "dataset": ds.provenance(), "torch": torch.__version__,
            "threads": torch.get_num_threads(), "device": str(device),
            "platform": platform.platform()}
    history = {"epoch": [], "loss": [], "wall_s": [], "lr": []}
    first = 1
    state = _read_checkpoint(out, c) if resume else None
    if state is not None:
        model.load_state_dict(state["state_dict"])
        opt.load_state_dict(state["optimizer"])
        if sched is not None:
            sched.load_state_dict(state["scheduler"])
        gen.set_state(state["generator"])
        history = {k: list(v) for k, v in state["history"].items()}
        first = state["epoch"] + 1
        meta["resumed_at_epoch"] = state["epoch"]
    write_json(out / "config.json", meta)
    write_status(out, "running")
    groups = torch.unique(group)
    # the model the loss runs: mixed precision and compilation apply to training only
    compute = torch.bfloat16 if c.dtype == "bfloat16" else None
    set_compute_dtype(model, compute)
    fit_model = torch.compile(model, dynamic=False) if c.compile else model
    t_start = time.perf_counter() - (history["wall_s"][-1] if history["wall_s"] else 0.0)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=c.epochs, initial=first - 1, desc=f"{c.model} on {task.id}",
                   unit="epoch")
    status, stopped = "finished", None
    try:
        for epoch in range(first, c.epochs + 1):
            if c.batch == "group" and fits == "trajectory":
                order = groups[torch.randperm(len(groups), generator=gen)]
                batches = [torch.nonzero(group == g).squeeze(-1) for g in order]
            elif c.batch in ("full", "group"):
                batches = [torch.arange(len(x0))]
            else:
                perm = torch.randperm(len(x0), generator=gen)
                batches = list(perm.split(int(c.batch)))
            losses = []
            for idx in batches:
                idx = idx.to(device)
                loss = loss_fn(fit_model, x0[idx], target[idx], u[idx], task.dt, c.solver, fits)
                value = loss.item()
                if not math.isfinite(value):
                    last = history["loss"][-1] if history["loss"] else None
                    status = "diverged"
                    write_status(out, "diverged", epoch=epoch, last_finite_loss=last,
                                 reason=f"loss became {value}")
                    raise Diverged(f"{c.model} on {task.id}: loss became {value} in epoch "
                                   f"{epoch} (last finite epoch loss: {last})")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                if sched is not None:
                    sched.step()
                losses.append(value)
            history["epoch"].append(epoch)
            history["loss"].append(float(np.mean(losses)))
            history["wall_s"].append(time.perf_counter() - t_start)
            history["lr"].append(opt.param_groups[0]["lr"])      # after the epoch's updates
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{history['loss'][-1]:.3g}")
            if on_epoch is not None:
                set_compute_dtype(model, None)          # the hook sees the float32 model
                stop = on_epoch(epoch, model, history)
                set_compute_dtype(model, compute)
                if stop:
                    stopped = epoch
                    break
            if epoch % save_every == 0 and epoch < c.epochs:    # results as they go
                write_json(out / "history.json", history)
                _save_checkpoint(out / "checkpoint.pt", c, epoch, model, opt, sched, gen,
                                 history)                              # partial: not model.pt
    finally:
        set_compute_dtype(model, None)
        if bar is not None:
            bar.close()
        write_json(out / "history.json", history)
    _save_model(model, out / "model.pt")
    (out / "checkpoint.pt").unlink(missing_ok=True)
    write_status(out, status, epochs=c.epochs, updates=c.updates, wall_s=history["wall_s"][-1],
                 final_loss=history["loss"][-1], stopped_early=stopped)
    return Run(path=out, config=c, model=model, history=history, status=status)


CHECKPOINT_HEADER = b"symoden-bench checkpoint sha256="
"""A checkpoint file: this header, the SHA-256 (hex) of the rest and a newline, then the rest, a
`torch.save` of the training state. A damaged checkpoint is never resumed."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be trusted: damaged (its checksum fails) or unreadable."""


def _save_checkpoint(path: Path, c: TrainConfig, epoch, model, opt, sched, gen, history):
    """Everything a resumed run needs, atomically, with its checksum (`CHECKPOINT_HEADER`)."""
    import hashlib
    import io
    buf = io.BytesIO()
    torch.save({"config": dataclasses.asdict(c), "epoch": epoch, "spec": model.spec(),
                "state_dict": model.state_dict(), "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict() if sched is not None else None,
                "generator": gen.get_state(), "history": history}, buf)
    blob = buf.getvalue()
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(CHECKPOINT_HEADER + hashlib.sha256(blob).hexdigest().encode() + b"\n")
        f.write(blob)


def load_checkpoint(path) -> dict:
    """The training state in checkpoint ``path``, its checksum verified (one written before
    checkpoints had one is read as it is, with a warning); raises `CheckpointError`."""
    import hashlib
    import io
    path = Path(path)
    raw = path.read_bytes()
    if raw.startswith(CHECKPOINT_HEADER):
        head, _, blob = raw.partition(b"\n")
        if hashlib.sha256(blob).hexdigest().encode() != head[len(CHECKPOINT_HEADER):]:
            raise CheckpointError(f"{path} does not match its SHA-256 (damaged)")
    else:
        blob = raw
        warnings.warn(f"{path} has no checksum (an earlier version wrote it): resumed unverified")
    try:
        state = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
    except Exception as e:             # a torn or foreign file
        raise CheckpointError(f"{path} cannot be read ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path} is not a training checkpoint")
    return state


def _read_checkpoint(out: Path, c: TrainConfig):
    """The checkpoint in ``out`` if it is this config's and sound, else None (with a warning
    that says why, when there is a checkpoint: the run then starts afresh; a damaged one is set
    aside as ``checkpoint-damaged.pt``)."""
    path = out / "checkpoint.pt"
    if not path.exists():
        return None
    try:
        state = load_checkpoint(path)
    except CheckpointError as e:
        os.replace(path, out / "checkpoint-damaged.pt")
        warnings.warn(f"{e}: set aside as checkpoint-damaged.pt; training starts afresh")
        return None
    # keys a later version added take their defaults, so its checkpoints stay resumable
    stored = {**dataclasses.asdict(TrainConfig()), **state.get("config", {})}
    ours = dataclasses.asdict(c)
    if stored != ours or "optimizer" not in state:
        differ = sorted(k for k in ours if stored.get(k) != ours[k]) or ["its format"]
        warnings.warn(f"{path} is of another run (it differs in {', '.join(differ)}): training "
                      f"starts afresh")
        return None
    return state


def load_run(path) -> Run:
    """A run folder written by `train`; a missing or damaged file raises ValueError naming it."""
    path = Path(path)

    def read(name):
        try:
            return json.loads((path / name).read_text())
        except FileNotFoundError:
            raise ValueError(f"{path} is not a training run folder (missing {name})") from None
        except (OSError, ValueError) as e:
            raise ValueError(f"{path / name} is damaged ({e})") from None
    meta, status = read("config.json"), read("status.json").get("status")
    if status == "finished" and not (path / "model.pt").exists() and \
            "model_left_out" in (read_json(path / "result.json") or {}):
        raise ValueError(f"run {path}: its store keeps no models (result.json: model_left_out); "
                         f"retrain it from its spec.json with `symoden-bench run` into a store "
                         f"of your own")
    if status != "finished" or not (path / "model.pt").exists():
        raise ValueError(f"run {path} has no finished model (status: {status})")
    history = read("history.json")
    try:
        model = models.load(path / "model.pt")
    except Exception as e:               # a truncated or foreign file
        raise ValueError(f"{path / 'model.pt'} cannot be read ({type(e).__name__}: {e})") \
            from None
    config = TrainConfig(**meta["config"])
    _check_model_task(path, model, config.task)
    return Run(path=path, config=config, model=model, history=history, status=status)


def _check_model_task(path, model, task_name: str) -> None:
    """Refuse a model.pt that is not a model of the run's task (a file copied from another run),
    naming the task it was trained on (by its record, or else by its observations)."""
    from symoden_bench.models.base import Geometry
    want = Geometry.of(tasks.get(task_name))
    if model.geometry == want and model.task in (None, task_name):
        return
    known = model.task or next((t for t in tasks.names() if Geometry.of(tasks.get(t)) ==
                                model.geometry), "a task of other observations")
    raise ValueError(f"{path / 'model.pt'} is a model of {known} ({model.geometry.obs_dim} "
                     f"observations, {model.geometry.nu} controls), but the run is of {task_name} "
                     f"({want.obs_dim} observations, {want.nu} controls)")
