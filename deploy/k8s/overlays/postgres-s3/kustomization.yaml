# The cluster-storage variant of deploy/k8s/base: MLflow's backend store on PostgreSQL (a StatefulSet here, or an
# external database: drop postgres.yaml and point the Secret's `backend_uri` at it) and its artifacts in an S3
# bucket, both named by the Secret `mlflow-store` (README.md, "PostgreSQL and S3"). Everything else is the base.
#   kubectl apply -k deploy/k8s/overlays/postgres-s3 -l talon.io/stage=base
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
  - postgres.yaml
patches:
  - path: mlflow-postgres-s3.yaml
# The base's image setting does not reach the image this overlay's patch sets: set it here too (tests/deploy
# checks that every Ray and MLflow container of the rendering runs the same registry image).
images:
  - name: talon
    newName: registry.example.com/talon
    newTag: 0.1.0
