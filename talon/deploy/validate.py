"""Validate `deploy/k8s/` offline: `python -m talon.deploy.validate [deploy/k8s] [--crds DIR]`.

Every `*.yaml` file must parse. Each document is checked against its schema, strictly (an unknown field, a
wrong type or a missing required field is an error): `ray.io` kinds against KubeRay's CRDs (`crds`), built-in
kinds against the Kubernetes OpenAPI schemas bundled in `kubernetes-validate` (its `-strict` variants, for
`KUBERNETES_VERSION`; it reports the first error of a document), then against the project's rules (`checks`).
`kustomization.yaml` must list exactly the other manifests of the folder, as `resources` or `patches`. A subfolder
with its own `kustomization.yaml` is an overlay of its parent (`resources: [..]`): each of its patches is merged
onto the parent's object of the same kind and name, and the merged object is what is checked. A problem reads
`FILE: KIND/NAME: JSON_PATH: message`, e.g. `raycluster.yaml: RayCluster/talon: $.spec.headGroupSpec.rayStartParms:
unknown field ...`. Exit status 1 when there is any, 2 when the CRDs are not found.
"""

from __future__ import annotations

import argparse
import difflib
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jsonschema
import yaml

from talon.deploy import checks
from talon.deploy.crds import CrdSchemas, crd_folder, load_crds

KUBERNETES_VERSION = "1.33"
KUSTOMIZATION = "kustomization.yaml"
KUSTOMIZE_API = "kustomize.config.k8s.io/v1beta1"


@dataclass(frozen=True)
class Problem:
    """One error: the file, the document (`Kind/name`, or `document N`), the JSON path and what is wrong."""

    file: Path
    doc: str
    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.doc}: {self.path}: {self.message}"


def json_path(parts: Sequence[Any], root: str = "$") -> str:
    """`["spec", "workerGroupSpecs", 0]` -> `$.spec.workerGroupSpecs[0]`."""
    for part in parts:
        root = checks.join(root, part)
    return root


def schema_findings(error: jsonschema.ValidationError) -> list[checks.Finding]:
    """One error as findings that name the field: an unknown field (with the closest known one) or a missing
    required field at its own path, anything else at the path of the offending value."""
    path = list(error.absolute_path)
    if error.validator == "additionalProperties" and error.validator_value is False:
        known = list((error.schema or {}).get("properties", {}))
        found = []
        for field in sorted(set(error.instance) - set(known)):
            close = difflib.get_close_matches(field, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(sorted(known))})"
            found.append((json_path([*path, field]), f"unknown field {field!r}{hint}"))
        return found
    if error.validator == "required":
        return [
            (json_path([*path, field]), f"missing required field {field!r}")
            for field in error.validator_value
            if field not in error.instance
        ]
    return [(json_path(path), error.message)]


def schema_check(doc: dict, crds: CrdSchemas, k8s_version: str) -> list[checks.Finding]:
    """The document against its kind's schema (see the module docstring)."""
    kind, api_version = doc.get("kind"), doc.get("apiVersion")
    if not isinstance(kind, str) or not isinstance(api_version, str):
        return [("$", "needs string `apiVersion` and `kind`")]
    if api_version.split("/")[0] == "ray.io":
        validator = crds.validator(kind)
        if validator is None or crds.api_versions[kind] != api_version:
            return [
                (
                    "$.kind",
                    f"{api_version} {kind} is not a kind of the KubeRay CRDs "
                    f"({', '.join(f'{v} {k}' for k, v in crds.api_versions.items())})",
                )
            ]
        errors = sorted(validator.iter_errors(doc), key=lambda e: [str(p) for p in e.absolute_path])
        return [finding for error in errors for finding in schema_findings(error)]
    import kubernetes_validate

    try:
        kubernetes_validate.validate(doc, k8s_version, strict=True)
    except kubernetes_validate.ValidationError as err:
        return schema_findings(err)
    except kubernetes_validate.SchemaNotFoundError as err:
        return [("$.kind", err.message)]
    return []


def project_checks(doc: dict, repo: Path) -> list[checks.Finding]:
    found = checks.check_security(doc) + checks.check_ray_cluster(doc)
    if doc.get("kind") == "RayService":
        found += checks.check_serve_config(doc, repo)
    if doc.get("kind") == "RayJob":
        found += checks.check_ray_job(doc, repo)
    if not (doc.get("metadata") or {}).get("name"):
        found.append(("$.metadata.name", "missing"))
    return found


def check_kustomization(path: Path, doc: Any) -> list[checks.Finding]:
    """Its `resources` and `patches` are exactly the other YAML files of its folder, and each exists (a resource
    may also be a folder with a kustomization: the base of an overlay)."""
    if not isinstance(doc, dict) or doc.get("apiVersion") != KUSTOMIZE_API or doc.get("kind") != "Kustomization":
        return [("$", f"must be apiVersion {KUSTOMIZE_API}, kind Kustomization")]
    listed = doc.get("resources") or []
    found = [
        (f"$.resources[{i}]", f"{name} does not exist")
        for i, name in enumerate(listed)
        if not ((path.parent / name).is_file() or (path.parent / name / KUSTOMIZATION).is_file())
    ]
    patches = patch_files(path.parent, doc)
    found += [(f"$.patches[{i}]", f"{p.name} does not exist") for i, p in enumerate(patches) if not p.is_file()]
    others = sorted(p.name for p in manifest_files(path.parent) if p.name != KUSTOMIZATION)
    named = set(listed) | {p.name for p in patches}
    return found + [("$.resources", f"does not list {name}") for name in others if name not in named]


def patch_files(folder: Path, kustomization: Any) -> list[Path]:
    """The strategic-merge patch files a kustomization names (`patches: [{path: FILE}]`)."""
    entries = kustomization.get("patches") or [] if isinstance(kustomization, dict) else []
    return [folder / e["path"] for e in entries if isinstance(e, dict) and "path" in e]


def strategic_merge(base: Any, patch: Any) -> Any:
    """kustomize's strategic merge of `patch` onto `base`, as far as these manifests use it: mappings merge key by
    key, lists of named mappings (containers, env, volumes, ports) item by item on `name`, and anything else
    (`args`, scalars) is replaced. Written here because the validation runs without kustomize."""
    if isinstance(base, dict) and isinstance(patch, dict):
        return {**base, **{k: strategic_merge(base[k], v) if k in base else v for k, v in patch.items()}}
    named = [x for x in (base, patch) if isinstance(x, list) and x and all(isinstance(i, dict) and "name" in i
                                                                            for i in x)]
    if len(named) == 2:
        merged = {item["name"]: item for item in base}
        for item in patch:
            merged[item["name"]] = strategic_merge(merged[item["name"]], item) if item["name"] in merged else item
        return list(merged.values())
    return patch


def object_key(doc: dict) -> tuple[str, str]:
    return doc.get("kind", ""), (doc.get("metadata") or {}).get("name", "")


def patched_objects(folder: Path, kustomization: dict) -> list[tuple[Path, int, Any]]:
    """`(patch file, document index, merged object or None)` for each patch document of an overlay: the patch
    merged onto the object of the same kind and name among its base folders' manifests."""
    base = {object_key(d): d for name in kustomization.get("resources") or [] if (folder / name).is_dir()
            for path in manifest_files(folder / name) if path.name != KUSTOMIZATION
            for d in yaml.safe_load_all(path.read_text()) if isinstance(d, dict)}
    return [(path, i, strategic_merge(base[object_key(d)], d) if object_key(d) in base else None)
            for path in patch_files(folder, kustomization) if path.is_file()
            for i, d in enumerate(yaml.safe_load_all(path.read_text())) if isinstance(d, dict)]


def manifest_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix in (".yaml", ".yml") and p.is_file())


def label(doc: Any, index: int) -> str:
    if isinstance(doc, dict) and doc.get("kind"):
        return f"{doc['kind']}/{(doc.get('metadata') or {}).get('name', '?')}"
    return f"document {index}"


def validate_doc(path: Path, i: int, doc: Any, crds: CrdSchemas, repo: Path, k8s_version: str) -> list[Problem]:
    if not isinstance(doc, dict):
        return [Problem(path, label(doc, i), "$", "must be a mapping")]
    findings = schema_check(doc, crds, k8s_version) + project_checks(doc, repo)
    return [Problem(path, label(doc, i), p, m) for p, m in findings]


def validate_file(path: Path, crds: CrdSchemas, repo: Path, k8s_version: str = KUBERNETES_VERSION) -> list[Problem]:
    """Every document of one manifest file; `repo` is the repository the manifests refer to."""
    try:
        docs = [d for d in yaml.safe_load_all(path.read_text()) if d is not None]
    except yaml.YAMLError as err:
        return [Problem(path, "document ?", "$", f"does not parse: {err}")]
    if path.name == KUSTOMIZATION:
        return [Problem(path, "Kustomization", p, m) for doc in docs for p, m in check_kustomization(path, doc)]
    return [p for i, doc in enumerate(docs) for p in validate_doc(path, i, doc, crds, repo, k8s_version)]


def validate_folder(
    folder: Path, crds: CrdSchemas, repo: Path | None = None, k8s_version: str = KUBERNETES_VERSION
) -> list[Problem]:
    """Every manifest of `folder` and of its overlays (subfolders with a kustomization); `repo` defaults to two
    levels up: `deploy/k8s` -> the repository."""
    repo = repo or folder.resolve().parents[1]
    if not (folder / KUSTOMIZATION).is_file():
        return [Problem(folder / KUSTOMIZATION, "Kustomization", "$", "missing")]
    kustomization = yaml.safe_load((folder / KUSTOMIZATION).read_text())
    patches = set(patch_files(folder, kustomization))
    problems = [p for path in manifest_files(folder) if path not in patches
                for p in validate_file(path, crds, repo, k8s_version)]
    for path, i, merged in patched_objects(folder, kustomization):
        problems += (validate_doc(path, i, merged, crds, repo, k8s_version) if merged is not None else
                     [Problem(path, f"document {i}", "$", "patches no object of its base")])
    overlays = sorted(p.parent for p in folder.glob(f"*/{KUSTOMIZATION}"))
    return problems + [p for overlay in overlays for p in validate_folder(overlay, crds, repo, k8s_version)]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m talon.deploy.validate", description=__doc__.split("\n")[0])
    parser.add_argument("folder", type=Path, nargs="?", default=Path("deploy/k8s"))
    parser.add_argument(
        "--crds",
        type=Path,
        help="KubeRay CRD folder (default $TALON_KUBERAY_CRDS, else ../shared/kuberay-crds beside the repository)",
    )
    parser.add_argument("--repo", type=Path, help="the repository the manifests refer to (default FOLDER/../..)")
    parser.add_argument("--kubernetes-version", default=KUBERNETES_VERSION)
    args = parser.parse_args(argv)
    try:
        crds = load_crds(crd_folder(args.crds).resolve())
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    problems = validate_folder(args.folder, crds, args.repo, args.kubernetes_version)
    for problem in problems:
        print(problem)
    count = len(manifest_files(args.folder))
    print(
        f"{len(problems)} problems in {count} files of {args.folder}"
        if problems
        else f"{count} files of {args.folder} valid (KubeRay CRDs, Kubernetes {args.kubernetes_version}, project rules)"
    )
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
