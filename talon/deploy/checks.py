"""The project's rules for rendered objects, where no schema reaches: each returns `(json_path, message)`
findings, paths as in `schemas` (`$.spec.headGroupSpec.template`).

- `check_security`: every container of every pod template runs as non-root without privilege escalation and
  has CPU and memory requests and limits (a part of Pod Security `restricted`); env vars whose names
  look secret come from `valueFrom`; no Secret carries data (Secrets are created with kubectl).
- `check_serve_config`: a RayService's `serveConfigV2` (a string to the CRD) passes Ray Serve's
  `ServeDeploySchema`, each application's `args` pass this package's `ServeOptions`, its `import_path`
  resolves to a callable, and a replica's `gpus_per_replica` fits the pods of some worker group.
- `check_runtime_env`: a RayJob's `runtimeEnvYAML` (a string to the CRD) holds only Ray's runtime_env fields.
- `check_images`: across the Ray objects of one rendering, every Ray container runs one image (an overlay that
  patches a container and forgets kustomize's `images:` leaves the placeholder name behind); the reference is
  the image most of them run.
"""

from __future__ import annotations

import importlib
import re
from collections import Counter
from collections.abc import Iterator, Sequence
from typing import Any

import yaml

from talon.deploy.schemas import Finding, json_path

SECRET_NAME = re.compile(r"TOKEN|PASSWORD|SECRET|CREDENTIAL|ACCESS_KEY|PRIVATE_KEY")
GPU = "nvidia.com/gpu"
RAY_KINDS = ("RayCluster", "RayJob", "RayService")


def pod_specs(node: Any, path: tuple[str | int, ...] = ()) -> Iterator[tuple[tuple[str | int, ...], dict]]:
    """Every pod spec (a mapping with a `containers` list) inside an object, with its path as parts."""
    if isinstance(node, dict):
        if isinstance(node.get("containers"), list):
            yield path, node
        for key, value in node.items():
            yield from pod_specs(value, (*path, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from pod_specs(value, (*path, i))


def _container_findings(where: tuple[str | int, ...], container: dict[str, Any], pod: dict[str, Any]) -> list[Finding]:
    """One container's security context, resources and env, with the pod's security context as its default."""
    own = container.get("securityContext") or {}
    resources = container.get("resources") or {}
    found: list[Finding] = []
    if not own.get("runAsNonRoot", pod.get("runAsNonRoot")):
        found.append((json_path([*where, "securityContext", "runAsNonRoot"]), "must be true (pod or container)"))
    if own.get("allowPrivilegeEscalation") is not False:
        found.append((json_path([*where, "securityContext", "allowPrivilegeEscalation"]), "must be false"))
    found += [
        (json_path([*where, "resources", part, key]), "missing: CPU and memory need requests and limits")
        for part in ("requests", "limits")
        for key in ("cpu", "memory")
        if key not in (resources.get(part) or {})
    ]
    found += [
        (json_path([*where, "env", j]), f"{env['name']} must come from valueFrom, not a value in the manifest")
        for j, env in enumerate(container.get("env") or [])
        if SECRET_NAME.search(env.get("name", "")) and "value" in env
    ]
    return found


def check_security(obj: dict[str, Any]) -> list[Finding]:
    """Non-root, unprivileged, limited containers; secrets only by reference (see the module docstring)."""
    found: list[Finding] = []
    if obj.get("kind") == "Secret" and (obj.get("data") or obj.get("stringData")):
        found.append(("$.data", "secret values do not belong in manifests: create the Secret with kubectl"))
    for path, spec in pod_specs(obj):
        for group in ("initContainers", "containers"):
            for i, container in enumerate(spec.get(group) or []):
                found += _container_findings((*path, group, i), container, spec.get("securityContext") or {})
    return found


def _resolve(import_path: str) -> str | None:
    """None when `module:attr` (or `module.attr`) imports and is callable, else why not."""
    module, sep, attr = import_path.partition(":")
    if not sep:
        module, _, attr = import_path.rpartition(".")
    try:
        target = getattr(importlib.import_module(module), attr)
    except Exception as err:  # whatever fails while importing, the path does not resolve
        return f"{import_path!r} does not resolve: {type(err).__name__}: {err}"
    return None if callable(target) else f"{import_path!r} is not callable"


def _pod_gpus(group: dict[str, Any]) -> float:
    """The `nvidia.com/gpu` limits of a worker group's pod, summed over its containers."""
    containers = ((group.get("template") or {}).get("spec") or {}).get("containers") or []
    return sum(float(((c.get("resources") or {}).get("limits") or {}).get(GPU, 0)) for c in containers)


def check_serve_config(obj: dict[str, Any]) -> list[Finding]:
    """A RayService's serveConfigV2 (see the module docstring); other kinds have none."""
    if obj.get("kind") != "RayService":
        return []
    from pydantic import ValidationError
    from ray.serve.schema import ServeDeploySchema

    from talon.serve.options import ServeOptions

    root = ("spec", "serveConfigV2")
    spec = obj.get("spec") or {}
    try:
        config = yaml.safe_load(spec.get("serveConfigV2") or "")
        ServeDeploySchema.model_validate(config)
    except yaml.YAMLError as err:
        return [(json_path(root), f"does not parse: {err}")]
    except ValidationError as err:
        return [(json_path([*root, *e["loc"]]), e["msg"]) for e in err.errors()]
    groups = (spec.get("rayClusterConfig") or {}).get("workerGroupSpecs") or []
    most = max((_pod_gpus(g) for g in groups), default=0.0)
    found: list[Finding] = []
    for i, app in enumerate(config["applications"]):
        where = (*root, "applications", i)
        args = app.get("args") or {}
        try:
            ServeOptions.model_validate(args)
        except ValidationError as err:
            found += [(json_path([*where, "args", *e["loc"]]), e["msg"]) for e in err.errors()]
        if (problem := _resolve(app["import_path"])) is not None:
            found.append((json_path([*where, "import_path"]), problem))
        gpus = args.get("gpus_per_replica") or 0
        if isinstance(gpus, int | float) and gpus > most:
            found.append((json_path([*where, "args", "gpus_per_replica"]),
                          f"is {gpus:g} but no worker group's pods have that many {GPU} (limits)"))
    return found


def check_runtime_env(obj: dict[str, Any]) -> list[Finding]:
    """A RayJob's runtimeEnvYAML (see the module docstring); other kinds have none."""
    if obj.get("kind") != "RayJob":
        return []
    from ray.runtime_env import RuntimeEnv

    where = "$.spec.runtimeEnvYAML"
    try:
        runtime_env = yaml.safe_load((obj.get("spec") or {}).get("runtimeEnvYAML") or "{}")
    except yaml.YAMLError as err:
        return [(where, f"does not parse: {err}")]
    if not isinstance(runtime_env, dict):
        return [(where, "must be a mapping")]
    known = RuntimeEnv.known_fields
    return [(f"{where}.{key}", "is not a runtime_env field") for key in runtime_env if key not in known]


def ray_images(obj: dict[str, Any]) -> list[tuple[str, str]]:
    """`(json_path, image)` of every container in a Ray object's pod templates; empty for other kinds."""
    if obj.get("kind") not in RAY_KINDS:
        return []
    return [(json_path([*path, "containers", i, "image"]), c.get("image", ""))
            for path, spec in pod_specs(obj) for i, c in enumerate(spec["containers"])]


def check_images(objects: Sequence[dict[str, Any]]) -> list[list[Finding]]:
    """Per object of one rendering, the Ray containers whose image is not the one most Ray containers run."""
    images = [ray_images(obj) for obj in objects]
    counts = Counter(image for found in images for _, image in found)
    common = counts.most_common(1)[0][0] if counts else None
    return [[(path, f"runs {image!r}, not {common!r} as the other Ray containers do")
             for path, image in found if image != common] for found in images]
