# The paper's main sweep as a batch job: KubeRay creates a Ray cluster (the `spec` of raycluster.yaml,
# repeated here as `rayClusterSpec`; tests/deploy checks they are equal), submits the entrypoint from a
# submitter pod (K8sJobMode), and deletes the cluster `ttlSecondsAfterFinished` after the job ends.
# The code comes from the image: `working_dir` is the image's copy of this repository (deploy/docker/Dockerfile),
# which the submitter uploads. `--workdir` is on the shared volume, so shards, Ray Train/Tune storage and the
# report survive the cluster; `--resume` makes a retry (`backoffLimit`) finish the sweep instead of refusing it.
# MLflow is the in-cluster server (MLFLOW_TRACKING_URI of the Ray pods); the best trial becomes
# `models:/talon@champion`, which rayservice-pose.yaml serves.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: talon-sweep-paper-main
  namespace: talon
  labels:
    app.kubernetes.io/name: talon-sweep
    app.kubernetes.io/part-of: talon
    talon.io/stage: sweep
spec:
  entrypoint: python ray_jobs/sweep.py --space search_spaces/paper_main.yaml --workdir /mnt/talon/work --resume
  runtimeEnvYAML: |
    working_dir: /home/ray/talon
  submissionMode: K8sJobMode
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 3600
  activeDeadlineSeconds: 1209600
  backoffLimit: 2
  submitterConfig:
    backoffLimit: 2
  submitterPodTemplate:
    metadata:
      labels:
        app.kubernetes.io/part-of: talon
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 1000
        runAsGroup: 100
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: submitter
          image: talon:0.1.0
          resources:
            requests:
              cpu: 500m
              memory: 1Gi
            limits:
              cpu: "1"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: [ALL]
  rayClusterSpec:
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
