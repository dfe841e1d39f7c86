# The namespace every TALON object lives in. Pod Security: `baseline` is enforced and `restricted` is warned
# and audited. Every pod spec in deploy/k8s meets `restricted` (non-root uid 1000, no privilege escalation, all
# capabilities dropped, RuntimeDefault seccomp); containers that KubeRay injects on its own may not.
apiVersion: v1
kind: Namespace
metadata:
  name: talon
  labels:
    app.kubernetes.io/part-of: talon
    talon.io/stage: base
    pod-security.kubernetes.io/enforce: baseline
    pod-security.kubernetes.io/warn: restricted
    pod-security.kubernetes.io/audit: restricted
