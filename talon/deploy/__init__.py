"""Validation of the Kubernetes manifests that `kubectl kustomize` renders (`python -m talon.deploy.validate`).

`render` runs kustomize, `schemas` checks an object against its schema (the KubeRay v1.7.0 CRDs shipped in
`crds/`, the Kubernetes schemas of `kubernetes-validate`), `checks` holds the project's rules that no schema
states, and `validate` is the command line.
"""

try:  # the `deploy` extra: the service never needs it, the validator always does
    import jsonschema  # noqa: F401
    import kubernetes_validate  # noqa: F401
except ModuleNotFoundError as err:
    raise ModuleNotFoundError("talon.deploy needs the deploy extra: pip install 'talon[deploy]'") from err
