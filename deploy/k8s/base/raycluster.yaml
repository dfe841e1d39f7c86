# A long-lived Ray cluster for interactive work: `ray job submit --address ...` from a laptop (README.md).
# Head: no GPU and `num-cpus: 0`, so trials never land on it; it runs job drivers, the dashboard (8265) and the
# autoscaler. Workers: one A100 per pod, 10 CPUs (paper_main.yaml asks 8 per Train worker; the rest feed Ray
# Data), scaled 0..8 by the in-tree autoscaler (4 pods = one trial of paper_main.yaml).
# Every pod mounts the shared volume at /mnt/talon and /dev/shm in memory (Ray's object store, NCCL).
# Ray token auth: every Ray container gets RAY_AUTH_MODE=token and the token of the Secret `talon-ray-auth`
# (key `auth_token`, created by hand, see README.md); clients need the same token.
# rayjob-sweep.yaml embeds this same `spec` as its `rayClusterSpec` (tests/deploy checks they are equal).
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: talon
  namespace: talon
  labels:
    app.kubernetes.io/name: talon-ray
    app.kubernetes.io/part-of: talon
    talon.io/stage: base
spec:
  rayVersion: "2.61.0"
  authOptions:
    mode: token
    secretName: talon-ray-auth
  enableInTreeAutoscaling: true
  autoscalerOptions:
    upscalingMode: Default
    idleTimeoutSeconds: 600
    resources:
      requests:
        cpu: 500m
        memory: 512Mi
      limits:
        cpu: "1"
        memory: 1Gi
    securityContext:
      runAsNonRoot: true
      runAsUser: 1000
      allowPrivilegeEscalation: false
      capabilities:
        drop: [ALL]
      seccompProfile:
        type: RuntimeDefault
  headGroupSpec:
    rayStartParams:
      num-cpus: "0"
      dashboard-host: 0.0.0.0
    template:
      metadata:
        labels:
          app.kubernetes.io/part-of: talon
      spec:
        securityContext:
          runAsNonRoot: true
          runAsUser: 1000
          runAsGroup: 100
          fsGroup: 100
          seccompProfile:
            type: RuntimeDefault
        containers:
          - name: ray-head
            image: talon:0.1.0
            env:
              - name: MLFLOW_TRACKING_URI
                value: http://mlflow.talon.svc:5000
            ports:
              - name: gcs-server
                containerPort: 6379
              - name: dashboard
                containerPort: 8265
              - name: client
                containerPort: 10001
            resources:
              requests:
                cpu: "4"
                memory: 16Gi
              limits:
                cpu: "4"
                memory: 16Gi
            securityContext:
              allowPrivilegeEscalation: false
              capabilities:
                drop: [ALL]
            volumeMounts:
              - name: shared
                mountPath: /mnt/talon
              - name: dshm
                mountPath: /dev/shm
        volumes:
          - name: shared
            persistentVolumeClaim:
              claimName: talon-shared
          - name: dshm
            emptyDir:
              medium: Memory
              sizeLimit: 4Gi
  workerGroupSpecs:
    - groupName: a100
      replicas: 0
      minReplicas: 0
      maxReplicas: 8
      idleTimeoutSeconds: 600
      rayStartParams: {}
      template:
        metadata:
          labels:
            app.kubernetes.io/part-of: talon
        spec:
          automountServiceAccountToken: false
          nodeSelector:
            nvidia.com/gpu.product: NVIDIA-A100-SXM4-80GB
          tolerations:
            - key: nvidia.com/gpu
              operator: Exists
              effect: NoSchedule
          securityContext:
            runAsNonRoot: true
            runAsUser: 1000
            runAsGroup: 100
            fsGroup: 100
            seccompProfile:
              type: RuntimeDefault
          containers:
            - name: ray-worker
              image: talon:0.1.0
              env:
                - name: MLFLOW_TRACKING_URI
                  value: http://mlflow.talon.svc:5000
              resources:
                requests:
                  cpu: "10"
                  memory: 80Gi
                  nvidia.com/gpu: 1
                limits:
                  cpu: "10"
                  memory: 80Gi
                  nvidia.com/gpu: 1
              securityContext:
                allowPrivilegeEscalation: false
                capabilities:
                  drop: [ALL]
              volumeMounts:
                - name: shared
                  mountPath: /mnt/talon
                - name: dshm
                  mountPath: /dev/shm
          volumes:
            - name: shared
              persistentVolumeClaim:
                claimName: talon-shared
            - name: dshm
              emptyDir:
                medium: Memory
                sizeLimit: 32Gi
