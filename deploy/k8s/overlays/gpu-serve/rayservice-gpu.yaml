# Patch of the base RayService `talon-pose` (a strategic merge; for a custom resource kustomize replaces lists
# whole, so the worker group below is complete). serveConfigV2 is the base's with the replicas' hardware
# changed (tests/deploy checks that nothing else differs): one GPU and 4 CPUs per replica (the CPUs decode and
# crop the posted frames while the GPU runs the model). The worker group is the A100 group of raycluster.yaml,
# sized for one replica per pod; any GPU with CUDA works (change the nodeSelector to your nodes' label).
apiVersion: ray.io/v1
kind: RayService
metadata:
  name: talon-pose
  namespace: talon
spec:
  serveConfigV2: |
    proxy_location: EveryNode
    http_options:
      host: 0.0.0.0
      port: 8000
    applications:
      - name: talon
        route_prefix: /
        import_path: talon.serve:build_app
        args:
          model: models:/talon@champion
          backend: torch
          tracking_uri: http://mlflow.talon.svc:5000
          max_frames: 64
          max_payload_mb: 50
          max_batch_clips: 16
          max_ongoing_requests: 16
          replicas: 1
          cpus_per_replica: 4
          gpus_per_replica: 1
          health_check_period_s: 10
  rayClusterConfig:
    workerGroupSpecs:
      - groupName: gpu
        replicas: 1
        minReplicas: 1
        maxReplicas: 4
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
                  - name: TALON_API_TOKEN
                    valueFrom:
                      secretKeyRef:
                        name: talon-api-token
                        key: token
                ports:
                  - name: serve
                    containerPort: 8000
                readinessProbe:
                  httpGet:
                    path: /-/healthz
                    port: 8000
                  periodSeconds: 5
                  timeoutSeconds: 2
                  failureThreshold: 1
                livenessProbe:
                  httpGet:
                    path: /api/local_raylet_healthz
                    port: 52365
                  initialDelaySeconds: 30
                  periodSeconds: 10
                  timeoutSeconds: 2
                  failureThreshold: 120
                resources:
                  requests:
                    cpu: "6"
                    memory: 32Gi
                    nvidia.com/gpu: 1
                  limits:
                    cpu: "6"
                    memory: 32Gi
                    nvidia.com/gpu: 1
                securityContext:
                  allowPrivilegeEscalation: false
                  capabilities:
                    drop: [ALL]
                volumeMounts:
                  - name: shared
                    mountPath: /mnt/talon
                    readOnly: true
                  - name: dshm
                    mountPath: /dev/shm
            volumes:
              - name: shared
                persistentVolumeClaim:
                  claimName: talon-shared
                  readOnly: true
              - name: dshm
                emptyDir:
                  medium: Memory
                  sizeLimit: 8Gi
