"""One rendered Kubernetes object against its schema, strictly: an unknown field, a wrong type or a missing
required field is an error, as with `kubectl apply --validate=strict`.

`ray.io` kinds are checked against the KubeRay v1.7.0 CRDs shipped in this package (`crds/`): the schema of a
kind is the `openAPIV3Schema` of the CRD version `v1` whose `spec.names.kind` is that kind, as JSON Schema
(`strict_schema`). Built-in kinds are checked against the Kubernetes OpenAPI schemas bundled in
`kubernetes-validate` (offline; it reports the first error of an object). Not covered: the CRDs' CEL rules
(`x-kubernetes-validations`), list-map key uniqueness and the KubeRay operator's own checks; a server-side
`kubectl apply --dry-run=server` does those.

A finding is `(json_path, message)`, the path written `$.spec.workerGroupSpecs[0].minReplicas` (`$` is the
object).
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from functools import lru_cache
from importlib import resources
from typing import Any

import jsonschema
import kubernetes_validate
import yaml

Finding = tuple[str, str]
KUBERNETES_VERSION = "1.33"
CRD_FILES = ("ray.io_rayclusters.yaml", "ray.io_rayjobs.yaml", "ray.io_rayservices.yaml")
CRD_VERSION = "v1"
INT_OR_STRING = [{"type": "integer"}, {"type": "string"}]


def json_path(parts: Sequence[str | int], root: str = "$") -> str:
    """`["spec", "workerGroupSpecs", 0]` -> `$.spec.workerGroupSpecs[0]`."""
    for part in parts:
        root = f"{root}[{part}]" if isinstance(part, int) else f"{root}.{part}"
    return root


def strict_schema(schema: Any) -> Any:
    """A copy of an OpenAPI v3 (structural) schema as JSON Schema: `x-kubernetes-int-or-string: true` becomes
    `anyOf: [{type: integer}, {type: string}]`, `nullable: true` also admits null, and an object schema that lists
    `properties` with neither `additionalProperties` nor `x-kubernetes-preserve-unknown-fields: true` is closed
    (`additionalProperties: false`), as the API server's strict field validation treats it."""
    if not isinstance(schema, dict):
        return schema
    out: dict[str, Any] = {}
    for key, value in schema.items():
        if key == "properties":
            out[key] = {name: strict_schema(sub) for name, sub in value.items()}
        elif key in ("items", "additionalProperties", "not"):
            out[key] = strict_schema(value)
        elif key in ("anyOf", "allOf", "oneOf"):
            out[key] = [strict_schema(sub) for sub in value]
        else:
            out[key] = value
    if out.get("x-kubernetes-int-or-string"):
        out.pop("type", None)
        out["anyOf"] = INT_OR_STRING
    if out.get("nullable") and isinstance(out.get("type"), str):
        out["type"] = [out["type"], "null"]
    preserved = out.get("x-kubernetes-preserve-unknown-fields")
    if "properties" in out and "additionalProperties" not in out and not preserved:
        out["additionalProperties"] = False
    return out


@lru_cache(maxsize=1)
def crd_validators() -> dict[tuple[str, str], jsonschema.protocols.Validator]:
    """A validator per `(apiVersion, kind)` of the shipped KubeRay CRDs (`("ray.io/v1", "RayCluster")`), read once
    per process."""
    folder = resources.files("talon.deploy") / "crds"
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    validators = {}
    for name in CRD_FILES:
        spec = yaml.load((folder / name).read_text(encoding="utf-8"), Loader=loader)["spec"]
        (served,) = [v for v in spec["versions"] if v["name"] == CRD_VERSION]
        key = (f"{spec['group']}/{CRD_VERSION}", spec["names"]["kind"])
        validators[key] = jsonschema.Draft7Validator(strict_schema(served["schema"]["openAPIV3Schema"]))
    return validators


def error_findings(error: jsonschema.ValidationError) -> list[Finding]:
    """One schema error as findings that name the field: an unknown field (with the closest known one) or a
    missing required field at its own path, anything else at the path of the offending value."""
    path = list(error.absolute_path)
    if error.validator == "additionalProperties" and error.validator_value is False:
        known = list((error.schema or {}).get("properties", {}))
        found = []
        for field in sorted(set(error.instance) - set(known)):
            close = difflib.get_close_matches(field, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            found.append((json_path([*path, field]), f"unknown field {field!r}{hint}"))
        return found
    if error.validator == "required":
        return [(json_path([*path, field]), f"missing required field {field!r}")
                for field in error.validator_value if field not in error.instance]
    return [(json_path(path), error.message)]


def schema_findings(obj: dict[str, Any], kubernetes_version: str = KUBERNETES_VERSION) -> list[Finding]:
    """`obj` against the schema of its `apiVersion` and `kind`; empty when it conforms. A `ray.io` kind that the
    CRDs do not define, or a built-in kind the bundled schemas lack, is a finding at `$.kind`."""
    kind, api_version = obj.get("kind"), obj.get("apiVersion")
    if not isinstance(kind, str) or not isinstance(api_version, str):
        return [("$", "needs string `apiVersion` and `kind`")]
    if api_version.split("/")[0] == "ray.io":
        validator = crd_validators().get((api_version, kind))
        if validator is None:
            known = ", ".join(" ".join(key) for key in crd_validators())
            return [("$.kind", f"{api_version} {kind} is not a kind of the KubeRay v1.7.0 CRDs ({known})")]
        errors = sorted(validator.iter_errors(obj), key=lambda e: [str(p) for p in e.absolute_path])
        return [finding for error in errors for finding in error_findings(error)]
    try:
        kubernetes_validate.validate(obj, kubernetes_version, strict=True)
    except kubernetes_validate.ValidationError as err:
        return error_findings(err)
    except kubernetes_validate.SchemaNotFoundError as err:
        return [("$.kind", err.message)]
    return []
