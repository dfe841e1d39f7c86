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

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field

from talon.config.schema import load_config
from talon.config.settings import ConfigError, Count, NonNegative, Positive, Settings, load_yaml, validated
from talon.data.formats import FORMATS

DISTRIBUTIONS = {"grid", "choice", "uniform", "loguniform", "randint"}
ROW_KEY = "__row"
SYNTHETIC = ("smoke", "demo")  # sizes of the embedded synthetic dataset (talon.data.embedded)


class Scheduler(Settings):
    type: Literal["asha", "fifo"] = "asha"
    time_attr: str = "epoch"
    max_t: Count = 150
    grace_period: Count = 5
    reduction_factor: Annotated[int, Field(ge=2)] = 2


class Resources(Settings):
    workers: Count = 1
    cpus_per_worker: Positive = 1.0
    gpus_per_worker: NonNegative = 0.0


class Dataset(Settings):
    root: str | None = None
    format: Literal[FORMATS] = "spades"
    synthetic: Literal[SYNTHETIC] = "smoke"


class SearchSpace(Settings):
    """A validated search-space file; `path` is where it was read from, `name` defaults to the file's stem."""

    path: Path
    name: str
    base: str
    dataset: Dataset = Dataset()
    overrides: dict[str, Any] = {}
    metric: Annotated[str, Field(pattern=r"^(val|train)/")] = "val/E_P"
    mode: Literal["min", "max"] = "min"
    num_samples: Count = 1
    scheduler: Scheduler = Scheduler()
    resources: Resources = Resources()
    max_concurrent_trials: Count = 1
    param_space: dict[str, dict[str, Any]] = {}
    configs: tuple[dict[str, Any], ...] = ()

    def trial_overrides(self, sampled: dict[str, Any]) -> dict[str, Any]:
        """The dotted overrides of one trial: space-wide overrides <- its explicit row <- its sampled keys."""
        row = self.configs[sampled[ROW_KEY]] if ROW_KEY in sampled else {}
        return {**self.overrides, **row, **{k: v for k, v in sampled.items() if k != ROW_KEY}}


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
    if not isinstance(args, tuple) or not args:  # YAML lists arrive as tuples (talon.config.settings.validated)
        raise ConfigError(f"{path}: param_space.{key}.{kind}: expected a non-empty list, got {args!r}")
    if kind in ("uniform", "loguniform", "randint") and (
            len(args) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args)
            or args[0] >= args[1]):
        raise ConfigError(f"{path}: param_space.{key}.{kind}: expected [low, high] numbers with low < high, "
                          f"got {list(args)!r}")
    return kind, args


def load_space(path: str | Path) -> SearchSpace:
    """Read and validate a search space file: its own keys through `SearchSpace`, then every override, row
    and sampled value by building the trial's config from the base preset."""
    path = Path(path)
    data = load_yaml(path)
    space = validated(SearchSpace, {"name": path.stem, **{k: v for k, v in data.items() if v is not None},
                                    "path": path}, source=str(path))
    try:
        load_config(space.base, space.overrides)
    except ConfigError as err:
        raise ConfigError(f"{path}: overrides: {err}") from err
    for key, spec in space.param_space.items():
        _kind, args = _distribution(key, spec, path)
        _check_values(space.base, key, args, path)
    for i, row in enumerate(space.configs):
        try:
            load_config(space.base, {**space.overrides, **row})
        except ConfigError as err:
            raise ConfigError(f"{path}: configs[{i}]: {err}") from err
    return space
