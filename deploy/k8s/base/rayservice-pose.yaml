# The pose endpoint: KubeRay starts a Ray cluster and deploys `serveConfigV2` on it; the Service
# `talon-pose-serve-svc` (port 8000) reaches the Serve proxies of ready pods.
#
# `serveConfigV2` is deploy/serve_config.yaml with exactly two values changed for the cluster (tests/deploy
# checks that nothing else differs): `http_options.host` is 0.0.0.0, so the proxy listens on the pod's address
# for the Service, and `tracking_uri` is the in-cluster MLflow Service of mlflow.yaml.
# Replicas run on CPU workers (`cpus_per_replica`); the model's backbone weights are read from the shared
# volume (read-only here). Endpoint auth: TALON_API_TOKEN from the Secret `talon-api-token` (key `token`),
# so /v1/* needs `Authorization: Bearer <token>`; /healthz stays open. Ray token auth as in raycluster.yaml.
# Probes: a worker is ready when its Serve proxy answers /-/healthz, alive while its raylet answers.
apiVersion: ray.io/v1
kind: RayService
metadata:
  name: talon-pose
  namespace: talon
  labels:
    app.kubernetes.io/name: talon-pose
    app.kubernetes.io/part-of: talon
    talon.io/stage: serve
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
          cpus_per_replica: 1
          gpus_per_replica: 0   # GPUs per replica (Ray num_gpus); model and inputs on its CUDA device
          health_check_period_s: 10
  rayClusterConfig:
    rayVersion: "2.61.0"
    authOptions:
      mode: token
      secretName: talon-ray-auth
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
                - name: serve
                  containerPort: 8000
              readinessProbe:
                httpGet:
                  path: /api/gcs_healthz
                  port: 8265
                periodSeconds: 5
                timeoutSeconds: 2
                failureThreshold: 10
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
                  cpu: "2"
                  memory: 8Gi
                limits:
                  cpu: "2"
                  memory: 8Gi
              securityContext:
                allowPrivilegeEscalation: false
                capabilities:
                  drop: [ALL]
              volumeMounts:
                - name: dshm
                  mountPath: /dev/shm
          volumes:
            - name: dshm
              emptyDir:
                medium: Memory
                sizeLimit: 2Gi
    workerGroupSpecs:
      - groupName: cpu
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
                  sizeLimit: 4Gi
