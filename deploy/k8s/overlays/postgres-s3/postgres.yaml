# PostgreSQL for MLflow's backend store: one replica on its own ReadWriteOnce volume, reachable only inside the
# namespace as mlflow-postgres:5432. User, password and database come from the Secret `mlflow-store`.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: mlflow-postgres
  namespace: talon
  labels:
    app.kubernetes.io/name: mlflow-postgres
    app.kubernetes.io/part-of: talon
    talon.io/stage: base
spec:
  serviceName: mlflow-postgres
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: mlflow-postgres
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mlflow-postgres
        app.kubernetes.io/part-of: talon
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
        runAsGroup: 999
        fsGroup: 999
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: postgres
          image: postgres:16.6
          env:
            - name: POSTGRES_USER
              valueFrom: {secretKeyRef: {name: mlflow-store, key: postgres_user}}
            - name: POSTGRES_PASSWORD
              valueFrom: {secretKeyRef: {name: mlflow-store, key: postgres_password}}
            - name: POSTGRES_DB
              value: mlflow
            - name: PGDATA
              value: /var/lib/postgresql/data/pgdata
          ports:
            - name: postgres
              containerPort: 5432
          readinessProbe:
            exec:
              command: [pg_isready, -h, 127.0.0.1, -d, mlflow]
            periodSeconds: 10
          livenessProbe:
            exec:
              command: [pg_isready, -h, 127.0.0.1, -d, mlflow]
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
              mountPath: /var/lib/postgresql/data
            - name: run
              mountPath: /var/run/postgresql
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: run
          emptyDir: {}
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 50Gi
---
apiVersion: v1
kind: Service
metadata:
  name: mlflow-postgres
  namespace: talon
  labels:
    app.kubernetes.io/name: mlflow-postgres
    app.kubernetes.io/part-of: talon
    talon.io/stage: base
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: mlflow-postgres
  ports:
    - name: postgres
      port: 5432
      targetPort: postgres
