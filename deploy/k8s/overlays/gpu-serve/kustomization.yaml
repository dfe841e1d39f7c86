# The GPU variant of the pose endpoint: the base with the RayService's replicas on GPU workers (one GPU each,
# the model and its inputs on the replica's CUDA device, bf16 autocast where the GPU has it: precision auto).
#   kubectl apply -k deploy/k8s/overlays/gpu-serve -l talon.io/stage=serve
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
patches:
  - path: rayservice-gpu.yaml
# The base's image setting does not reach the images this overlay's patch sets: set it here too (the validator
# checks that every Ray container of the rendering runs one image).
images:
  - name: talon
    newName: registry.example.com/talon
    newTag: 0.1.0
