# The MLflow tracking server the sweep logs to and the endpoint loads `models:/talon@champion` from.
#
# Backend store: SQLite on its own ReadWriteOnce volume (/mlflow/mlflow.db), so one replica, the Recreate
# strategy and one server worker (a single writer: SQLite locks under many writing processes). Artifact store:
# the same volume (/mlflow/artifacts), proxied by the server (`--serve-artifacts`): clients upload and download
# through http://mlflow.talon.svc:5000 and need no storage credentials. For more writers or HA, use PostgreSQL
# and an object store instead; README.md shows how, with the credentials in a Secret.
#
# `--allowed-hosts` lists the Host headers the server accepts: the in-cluster names of the Service below and
# localhost for `kubectl port-forward`. /health is exempt, so the kubelet's probes pass.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: mlflow-data
  namespace: talon
  labels:
    app.kubernetes.io/name: mlflow
    app.kubernetes.io/part-of: talon
    talon.io/stage: base
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 100Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: mlflow
  namespace: talon
  labels:
    app.kubernetes.io/name: mlflow
    app.kubernetes.io/part-of: talon
    talon.io/stage: base
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: mlflow
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mlflow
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
        - name: mlflow
          image: ghcr.io/mlflow/mlflow:v3.18.0
          command: [mlflow, server]
          args:
            - --host=0.0.0.0
            - --port=5000
            - --workers=1
            - --backend-store-uri=sqlite:////mlflow/mlflow.db
            - --serve-artifacts
            - --artifacts-destination=/mlflow/artifacts
            - --allowed-hosts=mlflow.talon.svc:5000,mlflow.talon.svc.cluster.local:5000,mlflow.talon:5000,mlflow:5000,localhost:5000,127.0.0.1:5000
          env:
            - name: HOME
              value: /tmp
          ports:
            - name: http
              containerPort: 5000
          readinessProbe:
            httpGet:
              path: /health
              port: http
            periodSeconds: 10
          livenessProbe:
            httpGet:
              path: /health
              port: http
            initialDelaySeconds: 30
            periodSeconds: 20
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              cpu: "2"
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: [ALL]
          volumeMounts:
            - name: data
              mountPath: /mlflow
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: mlflow-data
        - name: tmp
          emptyDir:
            sizeLimit: 10Gi
---
apiVersion: v1
kind: Service
metadata:
  name: mlflow
  namespace: talon
  labels:
    app.kubernetes.io/name: mlflow
    app.kubernetes.io/part-of: talon
    talon.io/stage: base
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: mlflow
  ports:
    - name: http
      port: 5000
      targetPort: http
