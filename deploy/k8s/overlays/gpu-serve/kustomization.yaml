# The GPU variant of the pose endpoint: the base with the RayService's replicas on GPU workers (one GPU each,
# the model and its inputs on the replica's CUDA device, bf16 autocast where the GPU has it: precision auto).
#   kubectl apply -k deploy/k8s/gpu-serve -l talon.io/stage=serve
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ..
patches:
  - path: rayservice-gpu.yaml
# The base's image setting does not reach objects its patches change: set it here too (tests/deploy checks that
# both agree).
images:
  - name: talon
    newName: registry.example.com/talon
    newTag: 0.1.0
