# The shared volume every Ray pod mounts at /mnt/talon (the paths of search_spaces/paper_main.yaml):
#   /mnt/talon/data/<dataset>   datasets (copied in once, see README.md)
#   /mnt/talon/weights/         DINOv3 backbone checkpoints
#   /mnt/talon/work/            the sweep's --workdir: shards/, ray_results/ (Ray Train/Tune storage), reports/
# ReadWriteMany because the Ray head and every GPU worker read and write it at once: it needs a storage class
# that offers RWX (NFS, CephFS, EFS, Filestore, Azure Files). Set `storageClassName` for your cluster (the
# kustomization can patch it); without one the cluster's default class is used, which must support RWX.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: talon-shared
  namespace: talon
  labels:
    app.kubernetes.io/part-of: talon
    talon.io/stage: base
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 2Ti
