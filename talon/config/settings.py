"""The settings machinery under `talon.config.schema`: a frozen, strict pydantic base, the number types its fields use,
errors that name each dotted key and its source, dotted overrides and the layered merge of nested mappings.

Kept here because pydantic does not do them: dotted keys (`model.adapter.depth=4`), the merge of a nested
mapping into a validated tree, and one `ConfigError` whose message names every bad key and the file it came
from. Any settings tree (the model's `TalonConfig`, Serve's options) builds on `Settings` and `validated`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, TypeVar

import yaml
from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from talon.cli.errors import InputError


class ConfigError(InputError):
    """A configuration value that is unknown, mistyped or out of range; the message names key and source."""


def yaml_number(value: Any) -> Any:
    """PyYAML reads `1e-3` (no dot) as a string; accept such numeric literals for float fields."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


Number = Annotated[float, BeforeValidator(yaml_number)]
Positive = Annotated[float, BeforeValidator(yaml_number), Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, BeforeValidator(yaml_number), Field(ge=0, allow_inf_nan=False)]
Fraction = Annotated[float, BeforeValidator(yaml_number), Field(ge=0, lt=1)]
Share = Annotated[float, BeforeValidator(yaml_number), Field(ge=0, le=1)]
Count = Annotated[int, Field(ge=1)]


def _odd(value: int) -> int:
    if value % 2 == 0:
        raise PydanticCustomError("odd", "must be odd so that frames stay aligned")
    return value


OddCount = Annotated[int, Field(ge=1), AfterValidator(_odd)]  # temporal kernels: centred on their frame


def _tuples(value: Any) -> Any:
    """YAML and JSON give lists; the settings hold tuples (hashable, comparable after a round trip)."""
    if isinstance(value, Mapping):
        return {k: _tuples(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    return value


class Settings(BaseModel):
    """Base of every settings tree: frozen (hashable, safe to share), unknown keys rejected, strict types (a
    string is not a number, a bool is not an integer; an integer is a valid float)."""

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)

    @model_validator(mode="before")
    @classmethod
    def _lists_as_tuples(cls, data: Any) -> Any:
        return _tuples(data) if isinstance(data, Mapping) else data


S = TypeVar("S", bound=BaseModel)


def _known_keys(cls: type[BaseModel], loc: tuple[Any, ...]) -> list[str]:
    """The field names of the model at `loc` (the parent of an unknown key)."""
    for part in loc:
        annotation = cls.model_fields[part].annotation if part in cls.model_fields else None
        if not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
            return []
        cls = annotation
    return sorted(cls.model_fields)


def _describe(err: Mapping[str, Any], cls: type[BaseModel]) -> str:
    """One pydantic error as `dotted.key: problem`, in the wording the project's messages have always used."""
    loc = tuple(p for p in err["loc"] if isinstance(p, str))
    key = ".".join(str(p) for p in err["loc"])
    value, kind = err["input"], err["type"]
    got = f"got {type(value).__name__} {value!r}"
    if kind == "missing" and isinstance(err["loc"][-1], int):  # a fixed-length tuple given too few items
        return f"{'.'.join(loc)}: too few items (no item {err['loc'][-1]})"
    if kind == "missing":
        return f"missing key {key!r}"
    if kind == "extra_forbidden":
        return f"unknown key {key!r} (known: {_known_keys(cls, loc[:-1])})"
    if kind == "value_error":  # a model validator's rule; its message starts with the field it names
        where = ".".join(loc)
        return f"{where}.{err['ctx']['error']}" if where else str(err["ctx"]["error"])
    expected = {"int_type": "an integer", "float_type": "a number", "bool_type": "bool", "string_type": "str",
                "tuple_type": "a list", "model_type": "a mapping", "dict_type": "a mapping"}.get(kind)
    if expected:
        return f"{key}: expected {expected}, {got}"
    if kind == "literal_error":
        return f"{key}: {value!r} is not one of {err['ctx']['expected']}"
    return f"{key}: {err['msg'][0].lower()}{err['msg'][1:]}, {got}"


def validated(cls: type[S], data: Any, source: str) -> S:
    """`cls` built from plain `data`; every problem is named in one `ConfigError` as
    `source: dotted.key: problem`."""
    try:
        return cls.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_explain(err, cls, source)) from None


def _explain(err: ValidationError, cls: type[BaseModel], source: str) -> str:
    """`source: key: problem; key: problem` for every error of `err`."""
    errors = err.errors()
    # a failed item also fails its container's own checks (`min_length`); report the item only
    errors = [e for e in errors if not any(len(o["loc"]) > len(e["loc"]) and o["loc"][:len(e["loc"])] == e["loc"]
                                           for o in errors)]
    return f"{source}: " + "; ".join(dict.fromkeys(_describe(e, cls) for e in errors))


def _deep_update(base: dict[str, Any], updates: Mapping[str, Any]) -> dict[str, Any]:
    """`base` with the nested mapping `updates` applied; a mapping meets a mapping key by key."""
    out = dict(base)
    for key, value in updates.items():
        current = out.get(key)
        out[key] = _deep_update(current, value) if isinstance(current, dict) and isinstance(value, Mapping) \
            else value
    return out


def _unflatten(dotted: Mapping[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for key, value in dotted.items():
        node = nested
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"key {key!r} conflicts with a value set for {part!r}")
        node[leaf] = value
    return nested


def merge(cfg: S, updates: Mapping[str, Any], source: str = "<overrides>") -> S:
    """A validated copy of `cfg` with nested or dotted (`{'adapter.depth': 4}`) updates applied; unknown keys,
    wrong types and broken bounds raise `ConfigError` naming the key and `source`."""
    if not isinstance(updates, Mapping):
        raise ConfigError(f"{source}: <root>: expected a mapping, got {updates!r}")
    plain = {k: v for k, v in updates.items() if "." not in k}
    nested = _unflatten({k: v for k, v in updates.items() if "." in k})
    data = _deep_update(_deep_update(cfg.model_dump(), plain), nested)
    return validated(type(cfg), data, source)


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """`['model.adapter.depth=4', 'loss.token.enabled=false']` -> dotted dict, values parsed as YAML scalars."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {item!r}: expected key.sub=value")
        out[key.strip()] = yaml.safe_load(raw) if raw.strip() else None
    return out


def load_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError as err:
        raise ConfigError(f"{path}: file not found") from err
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML: {getattr(err, 'problem', None) or err}{where}") from err
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def to_dict(cfg: BaseModel) -> dict[str, Any]:
    """Nested plain dict (tuples as lists) for YAML and JSON."""
    return cfg.model_dump(mode="json")


def flatten(cfg: BaseModel) -> dict[str, Any]:
    """Dotted params (`model.adapter.depth`) as logged to MLflow."""
    def walk(data: Mapping[str, Any], prefix: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, value in data.items():
            out.update(walk(value, f"{prefix}{name}.") if isinstance(value, Mapping) else {f"{prefix}{name}": value})
        return out

    return walk(to_dict(cfg), "")
