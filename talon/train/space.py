"""Search spaces: the YAML files under `search_spaces/` that describe a sweep.

Schema (every key optional except `base`; `search_spaces/README.md` documents it with examples):

    name: smoke                 # the sweep's stable name (default: the file's stem)
    base: tiny_cpu              # preset every trial starts from
    dataset: {root: null, format: spades, synthetic: smoke}   # root null: the embedded synthetic data
    overrides: {optim.epochs: 3}                   # dotted keys applied to every trial
    metric: val/E_P             # what ASHA and the ranking use
    mode: min
    num_samples: 1              # repeats of the whole grid (random draws for sampled keys)
    scheduler: {type: asha, time_attr: epoch, max_t: 3, grace_period: 1, reduction_factor: 2}
    resources: {workers: 1, cpus_per_worker: 1.0, gpus_per_worker: 0}
    max_concurrent_trials: 1
    param_space:                # dotted config keys -> one distribution each
      model.adapter.placement: {grid: [pre_mhsa, post_mhsa]}
      loss.token.sigma: {uniform: [0.2, 0.5]}
    configs:                    # explicit rows, each a dict of dotted keys (a grid over rows)
      - {model.adapter.placement: none, loss.token.enabled: false}

A bad key, an unknown distribution or a wrong type fails with the file and the key, before anything runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from talon.config import ConfigError, load_config, load_yaml, merge
from talon.data.formats import FORMATS

DISTRIBUTIONS = {"grid", "choice", "uniform", "loguniform", "randint"}
TOP_KEYS = {"name", "base", "dataset", "overrides", "metric", "mode", "num_samples", "scheduler", "resources",
            "max_concurrent_trials", "param_space", "configs"}
ROW_KEY = "__row"
SYNTHETIC = {"smoke", "demo"}  # sizes of the embedded synthetic dataset (talon.data.embedded)


@dataclass(frozen=True)
class Scheduler:
    type: str = "asha"
    time_attr: str = "epoch"
    max_t: int = 150
    grace_period: int = 5
    reduction_factor: int = 2


@dataclass(frozen=True)
class Resources:
    workers: int = 1
    cpus_per_worker: float = 1.0
    gpus_per_worker: float = 0.0


@dataclass(frozen=True)
class Dataset:
    root: str | None = None
    format: str = "spades"
    synthetic: str = "smoke"


@dataclass(frozen=True)
class SearchSpace:
    path: Path
    name: str
    base: str
    dataset: Dataset = field(default_factory=Dataset)
    overrides: dict[str, Any] = field(default_factory=dict)
    metric: str = "val/E_P"
    mode: str = "min"
    num_samples: int = 1
    scheduler: Scheduler = field(default_factory=Scheduler)
    resources: Resources = field(default_factory=Resources)
    max_concurrent_trials: int = 1
    param_space: dict[str, dict[str, Any]] = field(default_factory=dict)
    configs: list[dict[str, Any]] = field(default_factory=list)

    def trial_overrides(self, sampled: dict[str, Any]) -> dict[str, Any]:
        """The dotted overrides of one trial: space-wide overrides <- its explicit row <- its sampled keys."""
        row = self.configs[sampled[ROW_KEY]] if ROW_KEY in sampled else {}
        return {**self.overrides, **row, **{k: v for k, v in sampled.items() if k != ROW_KEY}}


def _section(cls: type, data: Any, path: Path, key: str) -> Any:
    """A section as its dataclass; unknown keys and wrong types fail through the config machinery."""
    return merge(cls(), data or {}, source=f"{path}: {key}")


def _check_values(base: str, key: str, values: list[Any], path: Path) -> None:
    """Every value a key may take must fit the config (type and range), checked by building the config."""
    for value in values:
        try:
            load_config(base, {key: value})
        except ConfigError as err:
            raise ConfigError(f"{path}: param_space/configs key {key!r}: {err}") from err


def _distribution(key: str, spec: Any, path: Path) -> tuple[str, Any]:
    if not isinstance(spec, dict) or len(spec) != 1:
        raise ConfigError(f"{path}: param_space.{key}: expected one of {sorted(DISTRIBUTIONS)} with its values, "
                          f"e.g. {{grid: [a, b]}}, got {spec!r}")
    (kind, args), = spec.items()
    if kind not in DISTRIBUTIONS:
        raise ConfigError(f"{path}: param_space.{key}: unknown distribution {kind!r} (known: {sorted(DISTRIBUTIONS)})")
    if not isinstance(args, list) or not args:
        raise ConfigError(f"{path}: param_space.{key}.{kind}: expected a non-empty list, got {args!r}")
    if kind in ("uniform", "loguniform", "randint") and (
            len(args) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args)
            or args[0] >= args[1]):
        raise ConfigError(f"{path}: param_space.{key}.{kind}: expected [low, high] numbers with low < high, "
                          f"got {args!r}")
    return kind, args


def load_space(path: str | Path) -> SearchSpace:
    """Read and validate a search space file."""
    path = Path(path)
    data = load_yaml(path)
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise ConfigError(f"{path}: unknown keys {unknown} (known: {sorted(TOP_KEYS)})")
    if "base" not in data:
        raise ConfigError(f"{path}: missing key 'base' (the preset every trial starts from)")
    base = data["base"]
    overrides = data.get("overrides") or {}
    try:
        load_config(base, overrides)
    except ConfigError as err:
        raise ConfigError(f"{path}: overrides: {err}") from err
    if data.get("mode", "min") not in ("min", "max"):
        raise ConfigError(f"{path}: mode: expected 'min' or 'max', got {data['mode']!r}")
    for key in ("num_samples", "max_concurrent_trials"):
        value = data.get(key, 1)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"{path}: {key}: expected a positive integer, got {value!r}")
    space = {}
    for key, spec in (data.get("param_space") or {}).items():
        kind, args = _distribution(key, spec, path)
        _check_values(base, key, args, path)
        space[key] = {kind: args}
    configs = data.get("configs") or []
    if not isinstance(configs, list) or not all(isinstance(r, dict) for r in configs):
        raise ConfigError(f"{path}: configs: expected a list of mappings of dotted keys")
    for i, row in enumerate(configs):
        try:
            load_config(base, {**overrides, **row})
        except ConfigError as err:
            raise ConfigError(f"{path}: configs[{i}]: {err}") from err
    dataset = _section(Dataset, data.get("dataset"), path, "dataset")
    if dataset.synthetic not in SYNTHETIC or dataset.format not in FORMATS:
        raise ConfigError(f"{path}: dataset: synthetic must be one of {sorted(SYNTHETIC)} and format one of "
                          f"{list(FORMATS)}, got {dataset.synthetic!r} / {dataset.format!r}")
    metric = data.get("metric", "val/E_P")
    if not isinstance(metric, str) or not metric.startswith(("val/", "train/")):
        raise ConfigError(f"{path}: metric: expected a reported metric such as 'val/E_P', got {metric!r}")
    scheduler = _section(Scheduler, data.get("scheduler"), path, "scheduler")
    if scheduler.type not in ("asha", "fifo"):
        raise ConfigError(f"{path}: scheduler.type: expected 'asha' or 'fifo', got {scheduler.type!r}")
    return SearchSpace(
        path=path, name=data.get("name") or path.stem, base=base,
        dataset=dataset, overrides=overrides, metric=metric, mode=data.get("mode", "min"),
        num_samples=data.get("num_samples", 1),
        scheduler=scheduler, resources=_section(Resources, data.get("resources"), path, "resources"),
        max_concurrent_trials=data.get("max_concurrent_trials", 1), param_space=space, configs=list(configs))
