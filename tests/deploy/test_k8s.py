"""deploy/k8s validates offline: KubeRay CRDs (strict), Kubernetes schemas, the project's rules; broken manifests
fail naming the file, the document and the field; the manifests agree with the Serve config, the entry
scripts, the Dockerfile and pyproject.toml."""

from __future__ import annotations

import copy
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
from packaging.specifiers import SpecifierSet
from packaging.version import Version

from talon.deploy import checks
from talon.deploy.crds import CRDS_ENV, CrdSchemas, crd_folder, load_crds, strict_schema
from talon.deploy.validate import (
    main,
    manifest_files,
    patched_objects,
    strategic_merge,
    validate_file,
    validate_folder,
)

REPO = Path(__file__).resolve().parents[2]
K8S = REPO / "deploy" / "k8s"
DOCKERFILE = REPO / "deploy" / "docker" / "Dockerfile"
RAY_KINDS = ("RayCluster", "RayJob", "RayService")


@pytest.fixture(scope="module")
def crds() -> CrdSchemas:
    try:
        return load_crds(crd_folder().resolve())
    except FileNotFoundError as err:  # CI has ../shared; a missing copy is a failure, not a skip
        pytest.fail(str(err))


def docs(name: str) -> list[dict]:
    return [d for d in yaml.safe_load_all((K8S / name).read_text()) if d]


def one(name: str) -> dict:
    (doc,) = docs(name)
    return doc


def ray_containers(doc: dict) -> list[dict]:
    return [c for _, spec in checks.pod_specs(doc) for c in spec["containers"] if c["name"].startswith("ray-")]


def test_every_manifest_validates(crds):
    problems = validate_folder(K8S, crds)
    assert not problems, "\n".join(map(str, problems))


def test_kustomization_lists_every_manifest():
    listed = one("kustomization.yaml")["resources"]
    files = [p.name for p in manifest_files(K8S) if p.name != "kustomization.yaml"]
    assert sorted(listed) == sorted(files) and len(listed) == len(set(listed))
    for name in files:  # README.md applies stage by stage: `kubectl apply -k deploy/k8s -l talon.io/stage=...`
        for doc in docs(name):
            assert doc["metadata"]["labels"]["talon.io/stage"] in ("base", "sweep", "serve"), name


def test_serve_config_v2_is_the_project_config_but_for_the_cluster_values():
    from ray.serve.schema import ServeDeploySchema

    from talon.serve.deployment import build_app

    cluster = yaml.safe_load(one("rayservice-pose.yaml")["spec"]["serveConfigV2"])
    project = yaml.safe_load((REPO / "deploy" / "serve_config.yaml").read_text())
    assert checks.serve_config_differences(cluster, project) == []
    # Expected by hand: the cluster's Serve config is the project's with exactly two values changed.
    assert cluster["http_options"]["host"] == "0.0.0.0" and project["http_options"]["host"] == "127.0.0.1"
    (cluster_app,), (project_app,) = cluster["applications"], project["applications"]
    assert cluster_app["args"]["tracking_uri"] == "http://mlflow.talon.svc:5000"
    assert project_app["args"].get("tracking_uri") != cluster_app["args"]["tracking_uri"]
    cluster_app["args"]["tracking_uri"] = project_app["args"].get("tracking_uri")
    if cluster_app["args"]["tracking_uri"] is None:
        del cluster_app["args"]["tracking_uri"]
    cluster["http_options"]["host"] = "127.0.0.1"
    assert cluster == project
    cluster = yaml.safe_load(one("rayservice-pose.yaml")["spec"]["serveConfigV2"])
    (app,) = ServeDeploySchema.model_validate(cluster).applications
    module, _, attr = app.import_path.partition(":")
    assert getattr(__import__(module, fromlist=[attr]), attr) is build_app


def test_mlflow_is_reachable_under_the_uri_the_ray_pods_use():
    _, deployment, service = docs("mlflow.yaml")
    meta, (port,) = service["metadata"], service["spec"]["ports"]
    host = f"{meta['name']}.{meta['namespace']}.svc:{port['port']}"
    assert checks.MLFLOW_URI == f"http://{host}"
    args = deployment["spec"]["template"]["spec"]["containers"][0]["args"]
    (allowed,) = [a.split("=", 1)[1] for a in args if a.startswith("--allowed-hosts=")]
    assert host in allowed.split(",") and "localhost:5000" in allowed.split(",")
    for name in ("raycluster.yaml", "rayjob-sweep.yaml", "rayservice-pose.yaml"):
        for container in ray_containers(one(name)):
            env = {e["name"]: e.get("value") for e in container["env"]}
            assert env["MLFLOW_TRACKING_URI"] == checks.MLFLOW_URI, (name, container["name"])


def test_rayjob_runs_the_paper_sweep_on_the_raycluster_spec():
    from talon.train.space import load_space

    job, cluster = one("rayjob-sweep.yaml"), one("raycluster.yaml")
    assert job["spec"]["rayClusterSpec"] == cluster["spec"]
    words = shlex.split(job["spec"]["entrypoint"])
    assert words[:4] == ["python", "ray_jobs/sweep.py", "--space", "search_spaces/paper_main.yaml"]
    assert (REPO / words[1]).is_file()
    space = load_space(REPO / words[3])
    assert space.dataset.root.startswith("/mnt/talon/") and words[words.index("--workdir") + 1].startswith(
        "/mnt/talon/"
    )
    (workers,) = cluster["spec"]["workerGroupSpecs"]
    limits = workers["template"]["spec"]["containers"][0]["resources"]["limits"]
    assert limits["nvidia.com/gpu"] == space.resources.gpus_per_worker
    assert float(limits["cpu"]) >= space.resources.cpus_per_worker
    assert workers["maxReplicas"] >= space.resources.workers * space.max_concurrent_trials
    spec = job["spec"]
    assert spec["shutdownAfterJobFinishes"] is True and spec["ttlSecondsAfterFinished"] > 0 and spec["backoffLimit"] > 0
    assert "--resume" in words  # a retry finishes the sweep rather than refusing it


def test_every_ray_pod_mounts_the_shared_volume_and_takes_the_ray_token_from_a_secret():
    for name in ("raycluster.yaml", "rayjob-sweep.yaml", "rayservice-pose.yaml"):
        doc = one(name)
        for path, spec in checks.ray_cluster_specs(doc):
            assert spec["authOptions"] == {"mode": "token", "secretName": "talon-ray-auth"}, path
        for container in ray_containers(doc):  # the endpoint's head hosts no replica and needs no volume
            mounts = {m["mountPath"]: m["name"] for m in container["volumeMounts"]}
            assert mounts.get("/mnt/talon") == "shared" or container["name"] == "ray-head" and "Service" in doc["kind"]
    worker = one("rayservice-pose.yaml")["spec"]["rayClusterConfig"]["workerGroupSpecs"][0]
    env = {e["name"]: e for e in worker["template"]["spec"]["containers"][0]["env"]}
    assert env["TALON_API_TOKEN"]["valueFrom"]["secretKeyRef"] == {"name": "talon-api-token", "key": "token"}
    assert all(d["kind"] != "Secret" for p in manifest_files(K8S) for d in yaml.safe_load_all(p.read_text()) if d)


def test_image_and_manifests_agree_with_pyproject():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    ranges = {re.split(r"[\[<>=!~ ]", dep, maxsplit=1)[0]: dep for dep in project["dependencies"]}
    text = DOCKERFILE.read_text()
    arg = dict(re.findall(r"^ARG (\w+)=(\S+)$", text, flags=re.M))
    assert Version(arg["RAY_VERSION"]) in SpecifierSet(ranges["ray"].split("]", 1)[1])
    assert Version(arg["TORCH_VERSION"]) in SpecifierSet(ranges["torch"][len("torch") :])
    python = re.fullmatch(r"py(\d)(\d+)", arg["PYTHON_TAG"])
    assert Version(f"{python[1]}.{python[2]}") in SpecifierSet(project["requires-python"])
    assert re.search(r"^FROM rayproject/ray:\$\{RAY_VERSION\}-\$\{PYTHON_TAG\}-gpu$", text, flags=re.M)
    for name in ("raycluster.yaml", "rayjob-sweep.yaml", "rayservice-pose.yaml"):
        for _, spec in checks.ray_cluster_specs(one(name)):
            assert spec["rayVersion"] == arg["RAY_VERSION"], name
    (workdir,) = re.findall(r"^WORKDIR (\S+)$", text, flags=re.M)
    job = one("rayjob-sweep.yaml")
    assert yaml.safe_load(job["spec"]["runtimeEnvYAML"])["working_dir"] == workdir
    for needed in ("ray_jobs", "search_spaces", "talon", "pyproject.toml"):
        assert re.search(rf"^COPY .*\b{needed}\b", text, flags=re.M), needed
        assert f"!{needed}" in (REPO / ".dockerignore").read_text()
    images = {
        c["image"]
        for p in manifest_files(K8S)
        for d in yaml.safe_load_all(p.read_text())
        if d
        for _, s in checks.pod_specs(d)
        for c in s["containers"]
    }
    (talon,) = [i["name"] for i in one("kustomization.yaml")["images"]]
    assert {i.split(":")[0] for i in images} == {talon, "ghcr.io/mlflow/mlflow"}


def _file(tmp_path: Path, name: str, index: int, change: Callable[[dict], None]) -> Path:
    """A copy of deploy/k8s/NAME in tmp_path with document `index` changed."""
    changed = copy.deepcopy(docs(name))
    change(changed[index])
    path = tmp_path / name
    path.write_text(yaml.safe_dump_all(changed, sort_keys=False))
    return path


def _serve(change: Callable[[dict], None]) -> Callable[[dict], None]:
    def apply(doc: dict) -> None:
        config = yaml.safe_load(doc["spec"]["serveConfigV2"])
        change(config)
        doc["spec"]["serveConfigV2"] = yaml.safe_dump(config, sort_keys=False)

    return apply


def _head(doc: dict) -> dict:
    return doc["spec"]["headGroupSpec"]


def _worker(doc: dict) -> dict:
    return doc["spec"]["workerGroupSpecs"][0]


def _args(config: dict) -> dict:
    return config["applications"][0]["args"]


SVC = "$.spec.serveConfigV2"
BROKEN = {
    "misspelt field": (
        "raycluster.yaml",
        0,
        lambda d: _head(d).update(rayStartParms=_head(d).pop("rayStartParams")),
        "$.spec.headGroupSpec.rayStartParms",
        "unknown field 'rayStartParms' (did you mean 'rayStartParams'?)",
    ),
    "misspelt group field": (
        "raycluster.yaml",
        0,
        lambda d: _worker(d).update(replica=_worker(d).pop("replicas")),
        "$.spec.workerGroupSpecs[0].replica",
        "unknown field 'replica'",
    ),
    "string for integer": (
        "raycluster.yaml",
        0,
        lambda d: _worker(d).update(minReplicas="one"),
        "$.spec.workerGroupSpecs[0].minReplicas",
        "'one' is not of type 'integer'",
    ),
    "missing required": (
        "raycluster.yaml",
        0,
        lambda d: _head(d).pop("template"),
        "$.spec.headGroupSpec.template",
        "missing required field 'template'",
    ),
    "integer for string": (
        "raycluster.yaml",
        0,
        lambda d: _head(d)["rayStartParams"].update({"num-cpus": 0}),
        "$.spec.headGroupSpec.rayStartParams.num-cpus",
        "not of type 'string'",
    ),
    "bad enum": (
        "raycluster.yaml",
        0,
        lambda d: d["spec"]["authOptions"].update(mode="password"),
        "$.spec.authOptions.mode",
        "is not one of ['disabled', 'token']",
    ),
    "replica bounds": (
        "raycluster.yaml",
        0,
        lambda d: _worker(d).update(minReplicas=9),
        "$.spec.workerGroupSpecs[0]",
        "minReplicas <= replicas <= maxReplicas",
    ),
    "pod field in a CRD": (
        "rayjob-sweep.yaml",
        0,
        lambda d: d["spec"]["rayClusterSpec"]["headGroupSpec"]["template"]["spec"].update(nodeSelectr={}),
        "$.spec.rayClusterSpec.headGroupSpec.template.spec.nodeSelectr",
        "unknown field",
    ),
    "root container": (
        "raycluster.yaml",
        0,
        lambda d: _head(d)["template"]["spec"]["securityContext"].update(runAsNonRoot=False),
        "$.spec.headGroupSpec.template.spec.containers[0].securityContext.runAsNonRoot",
        "must be true",
    ),
    "no limits": (
        "rayservice-pose.yaml",
        0,
        lambda d: d["spec"]["rayClusterConfig"]["workerGroupSpecs"][0]["template"]["spec"]["containers"][0][
            "resources"
        ].pop("limits"),
        "$.spec.rayClusterConfig.workerGroupSpecs[0].template.spec.containers[0].resources.limits.cpu",
        "missing",
    ),
    "secret value": (
        "rayservice-pose.yaml",
        0,
        lambda d: d["spec"]["rayClusterConfig"]["workerGroupSpecs"][0]["template"]["spec"]["containers"][0][
            "env"
        ].append({"name": "AWS_SECRET_ACCESS_KEY", "value": "x"}),
        "$.spec.rayClusterConfig.workerGroupSpecs[0].template.spec.containers[0].env[2]",
        "valueFrom",
    ),
    "serve schema": (
        "rayservice-pose.yaml",
        0,
        _serve(lambda c: c.update(proxy_location="Everywhere")),
        f"{SVC}.proxy_location",
        "Input should be",
    ),
    "serve required": (
        "rayservice-pose.yaml",
        0,
        _serve(lambda c: c["applications"][0].pop("import_path")),
        f"{SVC}.applications[0].import_path",
        "Field required",
    ),
    "serve arg": (
        "rayservice-pose.yaml",
        0,
        _serve(lambda c: _args(c).update(max_frame=_args(c).pop("max_frames"))),
        f"{SVC}.applications[0].args.max_frame",
        "Extra inputs are not permitted",
    ),
    "serve arg type": (
        "rayservice-pose.yaml",
        0,
        _serve(lambda c: _args(c).update(replicas="two")),
        f"{SVC}.applications[0].args.replicas",
        "valid integer",
    ),
    "import path": (
        "rayservice-pose.yaml",
        0,
        _serve(lambda c: c["applications"][0].update(import_path="talon.serve:build_ap")),
        f"{SVC}.applications[0].import_path",
        "does not resolve",
    ),
    "drift from serve_config.yaml": (
        "rayservice-pose.yaml",
        0,
        _serve(lambda c: _args(c).update(max_frames=32)),
        f"{SVC}.applications[talon].args.max_frames",
        "is 32 but deploy/serve_config.yaml has 64",
    ),
    "loopback in the cluster": (
        "rayservice-pose.yaml",
        0,
        _serve(lambda c: c["http_options"].update(host="127.0.0.1")),
        f"{SVC}.http_options.host",
        "must be '0.0.0.0' in the cluster",
    ),
    "missing space": (
        "rayjob-sweep.yaml",
        0,
        lambda d: d["spec"].update(entrypoint="python ray_jobs/sweep.py --space search_spaces/nope.yaml"),
        "$.spec.entrypoint",
        "search_spaces/nope.yaml",
    ),
    "missing script": (
        "rayjob-sweep.yaml",
        0,
        lambda d: d["spec"].update(entrypoint="python ray_jobs/swep.py"),
        "$.spec.entrypoint",
        "ray_jobs/swep.py is not a file of the repository",
    ),
    "unknown argument": (
        "rayjob-sweep.yaml",
        0,
        lambda d: d["spec"].update(entrypoint=d["spec"]["entrypoint"] + " --wrkdir /x"),
        "$.spec.entrypoint",
        "unknown arguments ['--wrkdir']",
    ),
    "bad override": (
        "rayjob-sweep.yaml",
        0,
        lambda d: d["spec"].update(entrypoint=d["spec"]["entrypoint"] + " train.batch_sise=2"),
        "$.spec.entrypoint",
        "batch_sise",
    ),
    "runtime env": (
        "rayjob-sweep.yaml",
        0,
        lambda d: d["spec"].update(runtimeEnvYAML="workdir: /home/ray/talon\n"),
        "$.spec.runtimeEnvYAML.workdir",
        "is not a runtime_env field",
    ),
    "job string for integer": (
        "rayjob-sweep.yaml",
        0,
        lambda d: d["spec"].update(ttlSecondsAfterFinished="1h"),
        "$.spec.ttlSecondsAfterFinished",
        "not of type 'integer'",
    ),
    "deployment field": (
        "mlflow.yaml",
        1,
        lambda d: d["spec"].update(replica=d["spec"].pop("replicas")),
        "$.spec.replica",
        "unknown field 'replica'",
    ),
    "deployment type": (
        "mlflow.yaml",
        1,
        lambda d: d["spec"].update(replicas="one"),
        "$.spec.replicas",
        "'one' is not of type 'integer'",
    ),
    "service port": (
        "mlflow.yaml",
        2,
        lambda d: d["spec"]["ports"][0].update(port="5000x"),
        "$.spec.ports[0].port",
        "not of type 'integer'",
    ),
    "pvc type": (
        "storage.yaml",
        0,
        lambda d: d.update(spec={"resources": {"requests": []}}),
        "$.spec.resources.requests",
        "is not of type 'object'",
    ),
    "service missing required": (
        "mlflow.yaml",
        2,
        lambda d: d["spec"]["ports"][0].pop("port"),
        "$.spec.ports[0].port",
        "missing required field 'port'",
    ),
}


@pytest.mark.parametrize("case", list(BROKEN), ids=list(BROKEN))
def test_a_broken_manifest_fails_naming_file_document_and_field(crds, tmp_path, case):
    name, index, change, path, message = BROKEN[case]
    doc = docs(name)[index]
    problems = validate_file(_file(tmp_path, name, index, change), crds, REPO)
    label = f"{doc['kind']}/{doc['metadata']['name']}"
    hits = [p for p in problems if p.path == path and message in p.message]
    assert hits, "\n".join(map(str, problems)) or "no problem reported"
    assert str(hits[0]).startswith(f"{tmp_path / name}: {label}: {path}: ")


def test_secret_values_and_unparsable_yaml_fail(crds, tmp_path):
    secret = tmp_path / "secret.yaml"
    secret.write_text("apiVersion: v1\nkind: Secret\nmetadata: {name: s, namespace: talon}\nstringData: {token: x}\n")
    assert any("secret values do not belong" in p.message for p in validate_file(secret, crds, REPO))
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: [unclosed\n")
    (problem,) = validate_file(bad, crds, REPO)
    assert "does not parse" in problem.message and problem.file == bad


def test_cli_passes_the_folder_and_fails_a_broken_copy(tmp_path, capsys):
    assert main([str(K8S)]) == 0
    assert "valid" in capsys.readouterr().out
    copy_dir = tmp_path / "deploy" / "k8s"
    shutil.copytree(K8S, copy_dir)
    (copy_dir / "extra.yaml").write_text((K8S / "storage.yaml").read_text().replace("accessModes", "accessMode"))
    assert main([str(copy_dir), "--repo", str(REPO)]) == 1
    out = capsys.readouterr().out
    assert f"{copy_dir / 'kustomization.yaml'}: Kustomization: $.resources: does not list extra.yaml" in out
    assert f"{copy_dir / 'extra.yaml'}: PersistentVolumeClaim/talon-shared: $.spec.accessMode: unknown field" in out


def test_missing_crds_fail_with_the_variable_to_set(tmp_path, monkeypatch):
    monkeypatch.setenv(CRDS_ENV, str(tmp_path))
    with pytest.raises(FileNotFoundError, match=f"{tmp_path}.*ray.io_rayclusters.yaml.*{CRDS_ENV}") as err:
        crd_folder()
    assert "kubectl get crd rayclusters.ray.io rayjobs.ray.io rayservices.ray.io -o yaml" in str(err.value)
    assert "Helm chart" in str(err.value)


def test_the_service_does_not_import_the_validators_dependencies():
    code = ("import sys, talon.cli, talon.serve.deployment, talon.train.driver, talon.evaluate.job; "
            "print(sorted(m for m in ('jsonschema', 'kubernetes_validate') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert done.stdout.strip() == "[]"


def test_strict_schema_maps_int_or_string_and_closes_objects():
    schema = strict_schema(
        {
            "type": "object",
            "properties": {
                "q": {"x-kubernetes-int-or-string": True, "type": "string"},
                "open": {"type": "object", "x-kubernetes-preserve-unknown-fields": True, "properties": {"a": {}}},
                "n": {"type": "string", "nullable": True},
            },
        }
    )
    assert schema["additionalProperties"] is False
    assert schema["properties"]["q"]["anyOf"] == [{"type": "integer"}, {"type": "string"}]
    assert "type" not in schema["properties"]["q"]
    assert "additionalProperties" not in schema["properties"]["open"]
    assert schema["properties"]["n"]["type"] == ["string", "null"]


OVERLAY = K8S / "postgres-s3"


def test_the_postgres_s3_overlay_gives_mlflow_a_database_and_a_bucket_from_one_secret():
    kustomization = yaml.safe_load((OVERLAY / "kustomization.yaml").read_text())
    assert kustomization["resources"][0] == ".." and kustomization["images"] == one("kustomization.yaml")["images"]
    ((_, _, mlflow),) = patched_objects(OVERLAY, kustomization)
    (container,) = mlflow["spec"]["template"]["spec"]["containers"]
    assert container["image"] == "talon"  # the project image: MLflow with psycopg and boto3 (pyproject.toml)
    assert "--backend-store-uri=$(MLFLOW_BACKEND_STORE_URI)" in container["args"]
    assert "--artifacts-destination=$(MLFLOW_ARTIFACTS_DESTINATION)" in container["args"]
    assert not any(a.startswith("--backend-store-uri=sqlite") for a in container["args"])
    env = {e["name"]: e["valueFrom"]["secretKeyRef"] for e in container["env"] if "valueFrom" in e}
    assert {ref["name"] for ref in env.values()} == {"mlflow-store"}
    assert {"MLFLOW_BACKEND_STORE_URI", "MLFLOW_ARTIFACTS_DESTINATION", "AWS_ACCESS_KEY_ID",
            "AWS_SECRET_ACCESS_KEY"} <= env.keys()
    # What the patch leaves alone is the base's: its security context, probes and resources.
    base = next(d for d in docs("mlflow.yaml") if d["kind"] == "Deployment")["spec"]["template"]["spec"]
    assert container["securityContext"] == base["containers"][0]["securityContext"]
    assert container["resources"] == base["containers"][0]["resources"]
    statefulset, service = [d for d in yaml.safe_load_all((OVERLAY / "postgres.yaml").read_text())]
    pg_env = {e["name"]: e.get("valueFrom", {}).get("secretKeyRef", {}).get("name") for e in
              statefulset["spec"]["template"]["spec"]["containers"][0]["env"]}
    assert pg_env["POSTGRES_PASSWORD"] == "mlflow-store" and service["metadata"]["name"] == "mlflow-postgres"


def test_strategic_merge_merges_maps_and_named_lists_and_replaces_the_rest():
    base = {"a": 1, "c": {"x": 1, "y": 2}, "containers": [{"name": "m", "image": "i", "args": ["--a", "--b"]}]}
    patch = {"c": {"y": 3}, "containers": [{"name": "m", "args": ["--z"]}, {"name": "n", "image": "j"}]}
    assert strategic_merge(base, patch) == {"a": 1, "c": {"x": 1, "y": 3}, "containers": [
        {"name": "m", "image": "i", "args": ["--z"]}, {"name": "n", "image": "j"}]}


def edited_copy(tmp_path: Path, name: str, old: str, new: str) -> tuple[Path, Path]:
    """A copy of deploy/k8s under `tmp_path` with `old` replaced by `new` in its file `name`: (folder, file)."""
    copy_dir = tmp_path / "deploy" / "k8s"
    shutil.copytree(K8S, copy_dir)
    path = copy_dir / name
    path.write_text(path.read_text().replace(old, new))
    return copy_dir, path


def test_an_overlay_patch_is_checked_merged_and_one_without_a_target_fails(crds, tmp_path):
    copy_dir, patch = edited_copy(tmp_path, "postgres-s3/mlflow-postgres-s3.yaml", "- --workers=4",
                                  "- --workers=4\n          privileged: true")
    problems = [str(p) for p in validate_folder(copy_dir, crds, REPO)]
    assert any(p.startswith(f"{patch}: Deployment/mlflow: $.spec.template.spec.containers[0].privileged: unknown "
                            "field") for p in problems), problems
    patch.write_text(patch.read_text().replace("name: mlflow\n  namespace", "name: mlflow-typo\n  namespace", 1))
    problems = [str(p) for p in validate_folder(copy_dir, crds, REPO)]
    assert f"{patch}: document 0: $: patches no object of its base" in problems, problems


GPU_OVERLAY = K8S / "gpu-serve"


def test_the_gpu_overlay_serves_one_replica_per_gpu_worker_and_changes_nothing_else():
    kustomization = yaml.safe_load((GPU_OVERLAY / "kustomization.yaml").read_text())
    assert kustomization["resources"][0] == ".." and kustomization["images"] == one("kustomization.yaml")["images"]
    ((_, _, service),) = patched_objects(GPU_OVERLAY, kustomization)
    base = one("rayservice-pose.yaml")
    gpu_config, base_config = (yaml.safe_load(d["spec"]["serveConfigV2"]) for d in (service, base))
    (gpu_args,), (base_args,) = ([a["args"] for a in c["applications"]] for c in (gpu_config, base_config))
    assert (gpu_args["gpus_per_replica"], base_args["gpus_per_replica"]) == (1, 0)
    for args in (gpu_args, base_args):  # the hardware keys aside, the Serve configs are the same
        for key in ("replicas", "cpus_per_replica", "gpus_per_replica"):
            args.pop(key)
    assert gpu_config == base_config
    (group,) = service["spec"]["rayClusterConfig"]["workerGroupSpecs"]
    (container,) = group["template"]["spec"]["containers"]
    limits = container["resources"]["limits"]
    assert limits["nvidia.com/gpu"] >= 1 and float(limits["cpu"]) >= 4  # one replica's GPU and CPUs fit a pod
    assert container["resources"]["requests"] == limits
    assert {"key": "nvidia.com/gpu", "operator": "Exists", "effect": "NoSchedule"} in group["template"]["spec"][
        "tolerations"]
    head = service["spec"]["rayClusterConfig"]["headGroupSpec"]
    assert head == base["spec"]["rayClusterConfig"]["headGroupSpec"]  # the patch leaves the head as it is
    assert service["spec"]["rayClusterConfig"]["authOptions"] == base["spec"]["rayClusterConfig"]["authOptions"]


def test_a_gpu_replica_with_no_gpu_worker_and_a_changed_model_argument_fail(crds, tmp_path):
    copy_dir, patch = edited_copy(tmp_path, "gpu-serve/rayservice-gpu.yaml", "nvidia.com/gpu: 1\n",
                                  "nvidia.com/gpu: 0\n")
    problems = [str(p) for p in validate_folder(copy_dir, crds, REPO)]
    where = "$.spec.serveConfigV2.applications[0].args.gpus_per_replica"
    assert any(p.startswith(f"{patch}: RayService/talon-pose: {where}: is 1 but no worker group") for p in problems
               ), problems
    patch.write_text(patch.read_text().replace("max_frames: 64", "max_frames: 32"))
    problems = [str(p) for p in validate_folder(copy_dir, crds, REPO)]
    assert any("$.spec.serveConfigV2.applications[talon].args.max_frames: is 32 but deploy/serve_config.yaml has 64"
               in p for p in problems), problems
