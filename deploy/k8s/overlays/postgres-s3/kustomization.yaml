# The cluster-storage variant of deploy/k8s: MLflow's backend store on PostgreSQL (a StatefulSet here, or an
# external database: drop postgres.yaml and point the Secret's `backend_uri` at it) and its artifacts in an S3
# bucket, both named by the Secret `mlflow-store` (README.md, "PostgreSQL and S3"). Everything else is the base.
#   kubectl apply -k deploy/k8s/postgres-s3 -l talon.io/stage=base
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ..
  - postgres.yaml
patches:
  - path: mlflow-postgres-s3.yaml
# The base's image setting does not reach objects its patches change: set it here too (tests/deploy checks that
# both agree).
images:
  - name: talon
    newName: registry.example.com/talon
    newTag: 0.1.0
