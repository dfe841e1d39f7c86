# `kubectl apply -k deploy/k8s/base -l talon.io/stage=<base|sweep|serve>` applies one stage (README.md: base
# first, then the sweep, then the endpoint once the sweep has registered a model); the overlays in ../overlays/
# build on this folder. `images` points the manifests' `talon` image at your registry:
#   (cd deploy/k8s/base && kustomize edit set image talon=REGISTRY/talon:TAG)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - namespace.yaml
  - storage.yaml
  - mlflow.yaml
  - raycluster.yaml
  - rayjob-sweep.yaml
  - rayservice-pose.yaml
images:
  - name: talon
    newName: registry.example.com/talon
    newTag: 0.1.0
