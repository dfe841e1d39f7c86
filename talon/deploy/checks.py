"""The project's own rules for `deploy/k8s/`, beyond what the schemas say.

Each check takes one parsed manifest document and returns `(json_path, message)` pairs; paths are written
`$.spec.headGroupSpec.template` (`$` is the document). Rules:

- security: every pod spec (any object with a `containers` list) runs as non-root with no privilege
  escalation, and every container has CPU and memory requests and limits; env vars whose names look secret
  come from `valueFrom`; no Secret carries data (Secrets are created with kubectl, never committed);
- KubeRay: each worker group has `minReplicas <= replicas <= maxReplicas`; the in-tree autoscaler's container
  is limited and non-root too;
- RayService: `serveConfigV2` passes Ray Serve's `ServeDeploySchema`, each application's `args` pass
  `ServeOptions`, its `import_path` resolves to a callable, and it equals `deploy/serve_config.yaml` except
  for `CLUSTER_VALUES` and the hardware of its replicas (`HARDWARE_ARGS`); replicas that ask for GPUs need a
  worker group whose pods have at least that many (`nvidia.com/gpu`);
- RayJob: `runtimeEnvYAML` has only Ray's runtime_env fields, the entrypoint's script exists in the repository,
  and a sweep's arguments parse, its search space loads and its overrides apply to the space's preset.
"""

from __future__ import annotations

import argparse
import importlib
import re
import shlex
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

Finding = tuple[str, str]
SECRET_NAME = re.compile(r"TOKEN|PASSWORD|SECRET|CREDENTIAL|ACCESS_KEY|PRIVATE_KEY")
MLFLOW_URI = "http://mlflow.talon.svc:5000"  # the Service of deploy/k8s/mlflow.yaml, from inside the namespace
# The only values a RayService's serveConfigV2 may change in deploy/serve_config.yaml, and what they must be.
CLUSTER_VALUES = {"$.http_options.host": "0.0.0.0", "$.applications[talon].args.tracking_uri": MLFLOW_URI}
# Arguments a cluster may set to its own hardware (any value ServeOptions accepts): how many replicas, and the
# CPUs and GPUs of each (the GPU variant, deploy/k8s/gpu-serve).
HARDWARE_ARGS = ("replicas", "cpus_per_replica", "gpus_per_replica")
GPU = "nvidia.com/gpu"


def join(path: str, key: str | int) -> str:
    """`$.a` + `b` -> `$.a.b`; `$.a` + 0 -> `$.a[0]`."""
    return f"{path}[{key}]" if isinstance(key, int) else f"{path}.{key}"


def pod_specs(node: Any, path: str = "$") -> Iterator[tuple[str, dict]]:
    """Every pod spec inside a document (Deployment templates, Ray group templates, submitter templates)."""
    if isinstance(node, dict):
        if isinstance(node.get("containers"), list):
            yield path, node
        for key, value in node.items():
            yield from pod_specs(value, join(path, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from pod_specs(value, join(path, i))


def _limited(resources: Any, path: str) -> list[Finding]:
    resources = resources if isinstance(resources, dict) else {}
    return [
        (join(join(join(path, "resources"), part), key), "missing: CPU and memory need requests and limits")
        for part in ("requests", "limits")
        for key in ("cpu", "memory")
        if key not in (resources.get(part) or {})
    ]


def check_security(doc: dict) -> list[Finding]:
    """Non-root pods, limited containers, secrets only by reference (see the module docstring)."""
    found: list[Finding] = []
    if doc.get("kind") == "Secret" and (doc.get("data") or doc.get("stringData")):
        found.append(("$.data", "secret values do not belong in manifests: create the Secret with kubectl"))
    for path, spec in pod_specs(doc):
        pod = spec.get("securityContext") or {}
        for group in ("initContainers", "containers"):
            for i, container in enumerate(spec.get(group) or []):
                where = join(join(path, group), i)
                own = container.get("securityContext") or {}
                if not own.get("runAsNonRoot", pod.get("runAsNonRoot")):
                    found.append((join(where, "securityContext.runAsNonRoot"), "must be true (pod or container)"))
                if own.get("runAsUser", pod.get("runAsUser")) == 0:
                    found.append((join(where, "securityContext.runAsUser"), "must not be 0"))
                if own.get("allowPrivilegeEscalation") is not False:
                    found.append((join(where, "securityContext.allowPrivilegeEscalation"), "must be false"))
                found += _limited(container.get("resources"), where)
                for j, env in enumerate(container.get("env") or []):
                    if SECRET_NAME.search(env.get("name", "")) and "value" in env:
                        found.append(
                            (
                                join(join(where, "env"), j),
                                f"{env['name']} must come from valueFrom (secretKeyRef), not a value in the manifest",
                            )
                        )
    return found


def ray_cluster_specs(doc: dict) -> Iterator[tuple[str, dict]]:
    """The RayCluster spec(s) of a RayCluster, RayJob or RayService, with their paths."""
    spec = doc.get("spec") or {}
    inner = {
        "RayCluster": ("$.spec", spec),
        "RayJob": ("$.spec.rayClusterSpec", spec.get("rayClusterSpec")),
        "RayService": ("$.spec.rayClusterConfig", spec.get("rayClusterConfig")),
    }.get(doc.get("kind", ""))
    if inner and isinstance(inner[1], dict):
        yield inner


def check_ray_cluster(doc: dict) -> list[Finding]:
    """Worker group replica bounds and the autoscaler container's limits and security context."""
    found: list[Finding] = []
    for path, spec in ray_cluster_specs(doc):
        for i, group in enumerate(spec.get("workerGroupSpecs") or []):
            low, high = group.get("minReplicas", 0), group.get("maxReplicas", 0)
            count = group.get("replicas", low)
            if all(isinstance(n, int) for n in (low, high, count)) and not low <= count <= high:
                found.append(
                    (
                        join(join(path, "workerGroupSpecs"), i),
                        f"needs minReplicas <= replicas <= maxReplicas, got {low}, {count}, {high}",
                    )
                )
        if spec.get("enableInTreeAutoscaling"):
            options = spec.get("autoscalerOptions") or {}
            where = join(path, "autoscalerOptions")
            found += _limited(options.get("resources"), where)
            context = options.get("securityContext") or {}
            if not context.get("runAsNonRoot") or context.get("allowPrivilegeEscalation") is not False:
                found.append(
                    (join(where, "securityContext"), "needs runAsNonRoot: true and allowPrivilegeEscalation: false")
                )
    return found


def flatten(node: Any, path: str = "$") -> dict[str, Any]:
    """Leaves by path; applications are keyed by name (`$.applications[talon].args.model`)."""
    if isinstance(node, dict):
        return {k: v for key, value in node.items() for k, v in flatten(value, join(path, key)).items()}
    if isinstance(node, list) and path == "$.applications":
        return {k: v for app in node for k, v in flatten(app, f"{path}[{app.get('name')}]").items()}
    return {path: node}


def serve_config_differences(cluster: dict, project: dict) -> list[Finding]:
    """Where `cluster` (a serveConfigV2) departs from `project` (deploy/serve_config.yaml) beyond
    `CLUSTER_VALUES` and `HARDWARE_ARGS`, and where it does not hold the values `CLUSTER_VALUES` requires."""
    ours, theirs = flatten(cluster), flatten(project)
    hardware = {f"$.applications[{app.get('name')}].args.{arg}" for app in cluster.get("applications") or []
                for arg in HARDWARE_ARGS}
    found = [
        (key, f"is {ours[key]!r} but must be {value!r} in the cluster")
        for key, value in CLUSTER_VALUES.items()
        if ours.get(key) != value
    ]
    for key in sorted(set(ours) | set(theirs)):
        if key in CLUSTER_VALUES or key in hardware or ours.get(key) == theirs.get(key):
            continue
        if key not in theirs:
            found.append((key, "is not in deploy/serve_config.yaml"))
        elif key not in ours:
            found.append((key, f"is missing (deploy/serve_config.yaml has {theirs[key]!r})"))
        else:
            found.append((key, f"is {ours[key]!r} but deploy/serve_config.yaml has {theirs[key]!r}"))
    return found


def _at(path: str, loc: tuple[str | int, ...]) -> str:
    """A pydantic error location under `path`: ("applications", 0, "name") -> `path.applications[0].name`."""
    for part in loc:
        path = join(path, part)
    return path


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


def check_serve_config(doc: dict, repo: Path) -> list[Finding]:
    """A RayService's serveConfigV2 (see the module docstring)."""
    from pydantic import ValidationError
    from ray.serve.schema import ServeDeploySchema

    from talon.serve.options import ServeOptions

    path = "$.spec.serveConfigV2"
    text = (doc.get("spec") or {}).get("serveConfigV2")
    if not isinstance(text, str):
        return [(path, "missing: the Serve config as a YAML string")]
    try:
        config = yaml.safe_load(text)
        ServeDeploySchema.model_validate(config)
    except yaml.YAMLError as err:
        return [(path, f"does not parse: {err}")]
    except ValidationError as err:
        return [(_at(path, e["loc"]), e["msg"]) for e in err.errors()]
    found = []
    for i, app in enumerate(config["applications"]):
        where = f"{path}.applications[{i}]"
        try:
            ServeOptions.model_validate(app.get("args") or {})
        except ValidationError as err:
            found += [(_at(join(where, "args"), e["loc"]), e["msg"]) for e in err.errors()]
        if (problem := _resolve(app["import_path"])) is not None:
            found.append((join(where, "import_path"), problem))
        found += _gpu_placement(doc, where, (app.get("args") or {}).get("gpus_per_replica", 0))
    project = yaml.safe_load((repo / "deploy" / "serve_config.yaml").read_text())
    return found + [(path + key[1:], message) for key, message in serve_config_differences(config, project)]


def _gpu_placement(doc: dict, where: str, gpus: float) -> list[Finding]:
    """A replica of `gpus` GPUs needs a worker group whose pods' containers have at least that many."""
    if not gpus:
        return []
    groups = ((doc.get("spec") or {}).get("rayClusterConfig") or {}).get("workerGroupSpecs") or []
    offered = [sum(float(((c.get("resources") or {}).get("limits") or {}).get(GPU, 0))
                   for c in ((g.get("template") or {}).get("spec") or {}).get("containers") or []) for g in groups]
    if max(offered, default=0.0) >= gpus:
        return []
    return [(f"{where}.args.gpus_per_replica",
             f"is {gpus:g} but no worker group's pods have that many {GPU} (limits): the replica can never start")]


def _sweep_parser() -> argparse.ArgumentParser:
    from talon.train.sweep_cli import add_sweep_arguments

    parser = argparse.ArgumentParser(prog="ray_jobs/sweep.py", exit_on_error=False)
    add_sweep_arguments(parser)
    return parser


ENTRY_PARSERS = {"ray_jobs/sweep.py": _sweep_parser}


def check_ray_job(doc: dict, repo: Path) -> list[Finding]:
    """A RayJob's runtime_env and entrypoint (see the module docstring)."""
    from ray.runtime_env import RuntimeEnv

    from talon.config import load_config
    from talon.settings import ConfigError, parse_overrides
    from talon.train.space import load_space

    spec, found = doc.get("spec") or {}, []
    try:
        runtime_env = yaml.safe_load(spec.get("runtimeEnvYAML") or "{}")
    except yaml.YAMLError as err:
        runtime_env = f"does not parse: {err}"
    if not isinstance(runtime_env, dict):
        found.append(("$.spec.runtimeEnvYAML", runtime_env if isinstance(runtime_env, str) else "must be a mapping"))
    else:
        found += [
            (f"$.spec.runtimeEnvYAML.{key}", "is not a runtime_env field")
            for key in runtime_env
            if key not in RuntimeEnv.known_fields
        ]
        env = runtime_env.get("env_vars") or {}
        if not isinstance(env, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in env.items()):
            found.append(("$.spec.runtimeEnvYAML.env_vars", "names and values must be strings"))
    try:
        words = shlex.split(spec.get("entrypoint") or "")
    except ValueError:  # unbalanced quotes
        words = []
    if len(words) < 2 or words[0] != "python":
        return found + [("$.spec.entrypoint", "must be `python SCRIPT [ARGS...]`")]
    script, args = words[1], words[2:]
    if not (repo / script).is_file():
        return found + [("$.spec.entrypoint", f"{script} is not a file of the repository")]
    if script not in ENTRY_PARSERS:
        return found
    try:
        parsed, unknown = ENTRY_PARSERS[script]().parse_known_args(args)
    except argparse.ArgumentError as err:
        return found + [("$.spec.entrypoint", f"{script}: {err}")]
    if unknown:
        found.append(("$.spec.entrypoint", f"{script}: unknown arguments {unknown}"))
    if parsed.space is not None:
        try:
            space = load_space(repo / parsed.space)
            load_config(space.base, {**space.overrides, **parse_overrides(parsed.overrides)})
        except (ConfigError, OSError) as err:
            found.append(("$.spec.entrypoint", f"{script}: {err}"))
    return found
