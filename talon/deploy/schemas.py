"""KubeRay's CRDs as strict JSON Schemas, so an unknown field fails as `kubectl apply --validate=strict` would.

Conventions (`../shared/kuberay-crds/README.md`): the schema of a kind is the `openAPIV3Schema` of the CRD
version `v1` whose `spec.names.kind` is that kind; `x-kubernetes-int-or-string: true` becomes
`anyOf: [{type: integer}, {type: string}]`; `nullable: true` also admits null; an object schema that lists
`properties` and has neither `additionalProperties` nor `x-kubernetes-preserve-unknown-fields: true` is
closed (`additionalProperties: false`). Not covered: CEL rules (`x-kubernetes-validations`) and list-map key
uniqueness (`x-kubernetes-list-map-keys`); the API server checks those.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import jsonschema
import yaml

from talon.errors import InputError

CRDS_ENV = "TALON_KUBERAY_CRDS"
REPO = Path(__file__).resolve().parents[2]
DEFAULT_CRDS = REPO.parent / "shared" / "kuberay-crds"
CRD_FILES = ("ray.io_rayclusters.yaml", "ray.io_rayjobs.yaml", "ray.io_rayservices.yaml")
VERSION = "v1"
INT_OR_STRING = [{"type": "integer"}, {"type": "string"}]


def crd_folder(explicit: str | Path | None = None) -> Path:
    """The folder of KubeRay CRDs: `explicit`, else `$TALON_KUBERAY_CRDS`, else `../shared/kuberay-crds`
    beside the repository. Raises `FileNotFoundError` naming what is missing and how to point at it."""
    folder = Path(explicit or os.environ.get(CRDS_ENV) or DEFAULT_CRDS)
    missing = [name for name in CRD_FILES if not (folder / name).is_file()]
    if missing:
        raise FileNotFoundError(
            f"KubeRay CRDs: {folder} lacks {', '.join(missing)}; set {CRDS_ENV} (or --crds) to a folder "
            f"holding them. Get them from your cluster with `kubectl get crd rayclusters.ray.io rayjobs.ray.io "
            f"rayservices.ray.io -o yaml` (one file per CRD, named as above), or from the `crds/` folder of "
            f"KubeRay's Helm chart (kuberay-operator) for the version in use (this project targets v1.7.0)"
        )
    return folder


def strict_schema(schema: Any) -> Any:
    """A copy of an OpenAPI v3 (structural) schema as JSON Schema, closed where the API server is strict."""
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
    if (
        "properties" in out
        and "additionalProperties" not in out
        and not out.get("x-kubernetes-preserve-unknown-fields")
    ):
        out["additionalProperties"] = False
    return out


@dataclass(frozen=True)
class CrdSchemas:
    """One validator per kind, with the `apiVersion` (`ray.io/v1`) the kind is served under."""

    validators: dict[str, jsonschema.protocols.Validator]
    api_versions: dict[str, str]

    def validator(self, kind: str) -> jsonschema.protocols.Validator | None:
        return self.validators.get(kind)


@lru_cache(maxsize=4)
def load_crds(folder: Path) -> CrdSchemas:
    """Read every CRD file of `folder` (see `crd_folder`) once per process."""
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    validators, api_versions = {}, {}
    for name in CRD_FILES:
        crd = yaml.load((folder / name).read_text(), Loader=loader)
        spec = crd["spec"]
        served = [v for v in spec["versions"] if v["name"] == VERSION]
        if not served:
            raise InputError(f"{folder / name}: no version {VERSION!r} in the CRD")
        kind = spec["names"]["kind"]
        schema = strict_schema(served[0]["schema"]["openAPIV3Schema"])
        validators[kind] = jsonschema.Draft7Validator(schema)
        api_versions[kind] = f"{spec['group']}/{VERSION}"
    return CrdSchemas(validators, api_versions)
