"""Offline validation of the Kubernetes deployment in `deploy/k8s/` (`python -m talon.deploy.validate`).

`crds` turns KubeRay's CustomResourceDefinitions into strict JSON Schemas, `checks` holds the project's own
rules (security, the embedded Serve config, the RayJob's entrypoint) and `validate` walks the folder.
"""

try:  # the `deploy` extra: the service never needs it, the validator always does
    import jsonschema  # noqa: F401
except ModuleNotFoundError as err:
    raise ModuleNotFoundError("talon.deploy needs the deploy extra: pip install 'talon[deploy]'") from err
