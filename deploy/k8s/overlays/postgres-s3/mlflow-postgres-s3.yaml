# Patch of the base's MLflow Deployment: PostgreSQL backend store and S3 artifacts, both from the Secret
# `mlflow-store` (keys `backend_uri`, `artifacts_destination`, `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`,
# and `AWS_ENDPOINT_URL` for an S3-compatible store other than AWS). The server keeps proxying artifacts
# (`--serve-artifacts`), so Ray pods and clients still need no storage credentials. It runs in the TALON image,
# which has MLflow with psycopg and boto3 (the stock MLflow image has neither driver). With PostgreSQL the
# server takes several workers.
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
  selector:
    matchLabels:
      app.kubernetes.io/name: mlflow
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mlflow
        app.kubernetes.io/part-of: talon
    spec:
      containers:
        - name: mlflow
          image: talon
          command: [mlflow, server]
          args:
            - --host=0.0.0.0
            - --port=5000
            - --workers=4
            - --backend-store-uri=$(MLFLOW_BACKEND_STORE_URI)
            - --serve-artifacts
            - --artifacts-destination=$(MLFLOW_ARTIFACTS_DESTINATION)
            - --allowed-hosts=mlflow.talon.svc:5000,mlflow.talon.svc.cluster.local:5000,mlflow.talon:5000,mlflow:5000,localhost:5000,127.0.0.1:5000
          env:
            - name: MLFLOW_BACKEND_STORE_URI
              valueFrom: {secretKeyRef: {name: mlflow-store, key: backend_uri}}
            - name: MLFLOW_ARTIFACTS_DESTINATION
              valueFrom: {secretKeyRef: {name: mlflow-store, key: artifacts_destination}}
            - name: AWS_ACCESS_KEY_ID
              valueFrom: {secretKeyRef: {name: mlflow-store, key: AWS_ACCESS_KEY_ID}}
            - name: AWS_SECRET_ACCESS_KEY
              valueFrom: {secretKeyRef: {name: mlflow-store, key: AWS_SECRET_ACCESS_KEY}}
            - name: AWS_ENDPOINT_URL
              valueFrom: {secretKeyRef: {name: mlflow-store, key: AWS_ENDPOINT_URL, optional: true}}
