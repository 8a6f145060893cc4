"""Benchmark presets: TOML files that name a sweep (tasks x families x sizes x horizons x seeds)
and its training settings, and their expansion into runs.

The presets ship in ``symoden_bench/presets/`` (``smoke``, ``quick``, ``paper``, ``sizes``,
``tau``); a path to any other TOML file of the same shape works too. A preset:

    [sweep]
    description = "..."
    tasks = "all"                # or a list of task names
    models = "all"               # or a list of families; pairs a family cannot model are skipped
    seeds = [0, 1, 2]
    n_train = [64]
    tau = [3]
    data_seed = 0

    [train]                      # any `TrainConfig` field but task/model/n_train/tau/seed/arch
    epochs = 1000                # or updates = 500: the same number of Adam updates for every
                                 # run, whatever its updates per epoch (epochs = updates / those)

    [arch.naive]                 # width overrides of one family
    hidden = [64, 64]

    [evaluate]
    enabled = true

    [control]                    # after training: control-benchmark cells of the models
    scenarios = ["paper"]        # scenario names or tags (`symoden_bench.closedloop.scenarios`)
    controllers = []             # default: each scenario's default controller
    n = 20                       # initial states per cell
    video = true                 # each scenario's video grid in the report

Every key and type is checked on load; an error names the file and the key.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:           # Python 3.10
    import tomli as tomllib

from symoden_bench import models, tasks
from symoden_bench.runspec import RunSpec, TrainConfig

PRESET_DIR = Path(__file__).resolve().parent / "presets"

_SWEEP_KEYS = {"description": str, "tasks": (str, list), "models": (str, list), "seeds": list,
               "n_train": list, "tau": list, "data_seed": int}
_TRAIN_KEYS = {"epochs": int, "batch": (str, int), "schedule": str, "lr": (float, int),
               "weight_decay": (float, int), "solver": str, "dtype": str, "device": str,
               "compile": bool, "updates": int}
_EVALUATE_KEYS = {"enabled": bool}
_CONTROL_KEYS = {"enabled": bool, "scenarios": (str, list), "controllers": list, "n": int,
                 "video": bool}


class PresetError(ValueError):
    """A preset (or an override) with an unknown key, a wrong type or an unknown name."""


def names() -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in PRESET_DIR.glob("*.toml")))


@dataclass
class Preset:
    """A loaded, checked preset. ``source``: the file it came from."""

    name: str
    source: str
    description: str
    tasks: list[str]
    models: list[str]
    seeds: list[int]
    n_train: list[int]
    tau: list[int]
    data_seed: int = 0
    train: dict = field(default_factory=dict)
    arch: dict = field(default_factory=dict)
    evaluate: bool = True
    control: tuple = ()
    control_controllers: tuple = ()
    control_n: int = 20
    control_video: bool = True

    def runs(self) -> list[RunSpec]:
        """Every run of the sweep, in a stable order. A family that fits derivatives (HNN) has no
        time horizon: it runs once per (task, n_train, seed), at the first tau."""
        out, seen = [], set()
        settings = dict(self.train)
        updates = settings.pop("updates", None)
        for task, model, n, tau, seed in itertools.product(self.tasks, self.models, self.n_train,
                                                           self.tau, self.seeds):
            if not models.supports(model, tasks.get(task)):
                continue
            if models.get(model).fits == "derivative":
                tau = self.tau[0]
            config = TrainConfig(task=task, model=model, n_train=n, tau=tau, seed=seed,
                                 data_seed=self.data_seed, arch=dict(self.arch.get(model, {})),
                                 **settings)
            if updates is not None:
                config = dataclasses.replace(config, epochs=_epochs_for(config, updates))
            spec = RunSpec(config, evaluate=self.evaluate)
            if spec.id not in seen:
                seen.add(spec.id)
                out.append(spec)
        return out

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _epochs_for(config: TrainConfig, updates: int) -> int:
    """The epochs that give the run ``config`` exactly ``updates`` Adam updates."""
    try:
        per = config.updates_per_epoch()
    except (ValueError, KeyError):    # a bad config: `from_dict` refuses it, as `resolved` words it
        return config.epochs
    if updates % per:
        raise PresetError(f"train.updates = {updates} is not a whole number of epochs of "
                          f"{config.model} on {config.task} ({per} updates an epoch)")
    return updates // per


def _check_type(where: str, key: str, value, expected) -> None:
    types = expected if isinstance(expected, tuple) else (expected,)
    if isinstance(value, bool) and bool not in types:
        ok = False
    else:
        ok = isinstance(value, types)
    if not ok:
        names_ = " or ".join(t.__name__ for t in types)
        raise PresetError(f"{where}: key {key!r} must be {names_}, got {value!r}")


def _int_list(where: str, key: str, value, least: int) -> list[int]:
    if not value or not all(isinstance(v, int) and not isinstance(v, bool) and v >= least
                            for v in value):
        raise PresetError(f"{where}: key {key!r} must be a non-empty list of integers >= {least}, "
                          f"got {value!r}")
    return list(value)


def _names(where: str, key: str, value, known: tuple[str, ...], kind: str,
           every: tuple[str, ...] | None = None) -> list[str]:
    if value == "all":
        return list(every or known)
    if isinstance(value, str) or not value:
        raise PresetError(f"{where}: key {key!r} must be \"all\" or a non-empty list of {kind}s")
    for v in value:
        if v not in known:
            raise PresetError(f"{where}: key {key!r}: unknown {kind} {v!r}; known: "
                              f"{', '.join(known)}")
    return list(value)


def _variants(value) -> tuple[str, ...]:
    """The task variants (``TASK+CONDITION``) that ``sweep.tasks`` names."""
    return tuple(v for v in value if isinstance(v, str) and "+" in v) \
        if isinstance(value, list) else ()


def _task_names(where: str, value):
    """``sweep.tasks`` with each variant checked (an unknown condition named in one line)."""
    for v in _variants(value):
        try:
            tasks.get(v)
        except KeyError as e:
            raise PresetError(f"{where}: key 'sweep.tasks': {e.args[0]}") from None
    return value


def _family(where: str, key: str, name) -> str:
    """The registered name of family ``name`` (a name or 'module:Class'), as a PresetError."""
    try:
        return models.resolve(name)
    except models.FamilyError as e:
        raise PresetError(f"{where}: {key}: {e}") from None


def _families(where: str, value):
    """``sweep.models`` with each 'module:Class' entry replaced by its family's name."""
    if isinstance(value, list):
        return [_family(where, "key 'sweep.models'", v) for v in value]
    return value


def _train_settings(source: str, train: dict) -> dict:
    """A preset's [train], with mixed precision replaced by float32 where the hardware has no
    bfloat16 path (one warning; the runs' ids then say float32, as they train)."""
    from symoden_bench.models.layers import slow_bfloat16
    train = dict(train)
    if "updates" in train and "epochs" in train:
        raise PresetError(f"{source}: [train] sets both epochs and updates; a budget is one of "
                          f"them")
    if train.get("updates", 1) < 1:
        raise PresetError(f"{source}: train.updates must be at least 1, got {train['updates']}")
    if train.get("dtype") == "bfloat16" and (why := slow_bfloat16(train.get("device", "cpu"))):
        print(f"warning: {source}: train.dtype = \"bfloat16\" falls back to float32: {why}",
              file=sys.stderr)
        train["dtype"] = "float32"
    return train


MAX_RUNS = 10_000
"""The largest grid a preset may expand to without ``force`` (a typo such as 10^6 seeds is
refused in one line, before any work)."""


def _control(source: str, section: dict) -> dict:
    """The Preset fields of a [control] section: the scenarios (names or tags, expanded;
    ``enabled = true`` alone: the ``paper`` scenarios), controllers, n and video."""
    from symoden_bench.closedloop import scenarios as sc
    if not section.get("enabled", "scenarios" in section):
        return {}
    named = section.get("scenarios", ["paper"])
    chosen = []
    for name in [named] if isinstance(named, str) else named:
        if not isinstance(name, str):
            raise PresetError(f"{source}: control.scenarios must list names or tags, got "
                              f"{name!r}")
        found = [n for n in sc.expand([name]) if n in sc.SCENARIOS]
        if not found:
            raise PresetError(f"{source}: control.scenarios: {name!r} is neither a scenario "
                              f"({', '.join(sc.SCENARIOS)}) nor a tag ({', '.join(sc.tags())})")
        chosen += [n for n in found if n not in chosen]
    shifted = [n for n in chosen if sc.SCENARIOS[n].nominal]
    if shifted:
        raise PresetError(f"{source}: control.scenarios: {', '.join(shifted)} score each "
                          f"family's best controller of a control benchmark's nominal cells; run "
                          f"them with: symoden-bench control-bench --scenarios robustness")
    from symoden_bench.closedloop import CONTROLLER_NAMES
    bad = [c for c in section.get("controllers", []) if c not in CONTROLLER_NAMES]
    if bad:
        raise PresetError(f"{source}: control.controllers: unknown {', '.join(map(repr, bad))}; "
                          f"known: {', '.join(CONTROLLER_NAMES)}")
    n = section.get("n", 20)
    if isinstance(n, bool) or n < 1:
        raise PresetError(f"{source}: key 'control.n' must be an integer >= 1, got {n!r}")
    return {"control": tuple(chosen), "control_controllers": tuple(section.get("controllers", ())),
            "control_n": n, "control_video": section.get("video", True)}


def from_dict(raw: dict, name: str, source: str, force: bool = False) -> Preset:
    """A checked `Preset` from the parsed TOML ``raw`` (errors name ``source`` and the key); a
    grid of more than `MAX_RUNS` runs is refused unless ``force``."""
    unknown = set(raw) - {"sweep", "train", "arch", "evaluate", "control"}
    if unknown:
        raise PresetError(f"{source}: unknown section(s) {', '.join(sorted(unknown))}; a preset "
                          f"has [sweep], [train], [arch.FAMILY], [evaluate], [control]")
    sections = {"sweep": _SWEEP_KEYS, "train": _TRAIN_KEYS, "evaluate": _EVALUATE_KEYS,
                "control": _CONTROL_KEYS}
    for section, keys in sections.items():
        body = raw.get(section, {})
        if not isinstance(body, dict):
            raise PresetError(f"{source}: [{section}] must be a table")
        for key, value in body.items():
            if key not in keys:
                raise PresetError(f"{source}: unknown key {section}.{key}; known keys of "
                                  f"[{section}]: {', '.join(keys)}")
            _check_type(source, f"{section}.{key}", value, keys[key])
    sw = raw.get("sweep", {})
    for key in ("tasks", "models", "seeds", "n_train", "tau"):
        if key not in sw:
            raise PresetError(f"{source}: missing key sweep.{key}")
    arch = raw.get("arch", {})
    for family, widths in arch.items():
        if _family(source, f"[arch.{family}]", family) != family:
            raise PresetError(f"{source}: [arch.{family}]: name the family by its name")
        if not isinstance(widths, dict):
            raise PresetError(f"{source}: [arch.{family}] must be a table of widths")
        for key, value in widths.items():
            if key == "eps":
                _check_type(source, f"arch.{family}.{key}", value, (float, int))
            else:
                _int_list(source, f"arch.{family}.{key}", value, 1)
    preset = Preset(
        name=name, source=source, description=sw.get("description", ""),
        tasks=_names(source, "sweep.tasks", _task_names(source, sw["tasks"]),
                     tasks.names(ablations=True) + _variants(sw["tasks"]), "task",
                     every=tasks.names()),
        models=_names(source, "sweep.models", _families(source, sw["models"]), models.names(),
                      "family"),
        seeds=_int_list(source, "sweep.seeds", sw["seeds"], 0),
        n_train=_int_list(source, "sweep.n_train", sw["n_train"], 1),
        tau=_int_list(source, "sweep.tau", sw["tau"], 1),
        data_seed=sw.get("data_seed", 0), train=_train_settings(source, raw.get("train", {})),
        arch=arch,
        evaluate=raw.get("evaluate", {}).get("enabled", True),
        **_control(source, raw.get("control", {})))
    grid = math.prod(len(v) for v in (preset.tasks, preset.models, preset.n_train, preset.tau,
                                      preset.seeds))
    if grid > MAX_RUNS and not force:
        raise PresetError(f"{source}: the sweep is a grid of {grid:,} runs, more than "
                          f"{MAX_RUNS:,}; pass --force to run it anyway")
    try:
        specs = preset.runs()
    except PresetError as e:                      # a budget in updates that is not whole epochs
        raise PresetError(f"{source}: {e.args[0] if e.args else e}") from None
    if not specs:
        raise PresetError(f"{source}: the sweep has no runs (no family supports its tasks)")
    from tqdm import tqdm
    # a bad value (lr = 2, tau = 30, ...) fails now; each model is built once (on the meta
    # device), so that this costs milliseconds a run
    for spec in tqdm(specs, desc="checking the preset's runs", unit="run", leave=False,
                     disable=len(specs) < 500 or None):
        try:
            spec.config.resolved()
        except (ValueError, KeyError) as e:
            raise PresetError(f"{source}: {e.args[0] if e.args else e}") from None
    return preset


def load(name_or_path: str, overrides: list[str] | tuple = (), values: dict | None = None,
         force: bool = False) -> Preset:
    """A preset by name (``quick``) or path (``my.toml``), with ``overrides`` ("train.epochs=200",
    "sweep.seeds=[0, 1]"; values in TOML syntax, bare words as strings), then ``values``
    (``{"sweep.seeds": [0, 1]}``: the same keys, values as data) applied before checking."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = PRESET_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise PresetError(f"unknown preset {name_or_path!r}; presets: {', '.join(names())} "
                              f"(or a path to a .toml file)")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise PresetError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise PresetError(f"{path}: not UTF-8 text (byte {e.start}: {e.reason}); a preset is a "
                          f"TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise PresetError(f"{path}: not valid TOML: {e}") from None
    for item in overrides:
        _set(raw, *_parse(item), str(path))
    for key, value in (values or {}).items():
        _set(raw, key, value, str(path))
    return from_dict(raw, path.stem, str(path), force=force)


def _parse(item: str) -> tuple[str, object]:
    """The key and value of an override ``SECTION.KEY=VALUE`` (TOML syntax, a bare word as a
    string)."""
    if "=" not in item:
        raise PresetError(f"override {item!r}: expected SECTION.KEY=VALUE, e.g. train.epochs=200")
    key, text = (s.strip() for s in item.split("=", 1))
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text                         # a bare word: a string (batch=full, device=cuda)
    return key, value


def _set(raw: dict, key: str, value, source: str) -> None:
    """Set ``SECTION.KEY`` of the raw preset ``raw`` (from ``source``) to ``value``."""
    parts = key.split(".")
    if len(parts) < 2 or not all(parts):
        raise PresetError(f"override {key!r}: the key must be SECTION.KEY (e.g. train.epochs)")
    node = raw
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise PresetError(f"override {key!r}: {p} is not a section of {source}")
    node[parts[-1]] = value
