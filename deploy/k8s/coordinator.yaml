# The sweep coordinator on Kubernetes: one replica (SQLite has one writer), its SQLite file
# on a PersistentVolumeClaim, probes on /healthz, the bearer token from a Secret.
# Create the Secret first:
#   kubectl create secret generic sweep-token --from-literal=token="$(openssl rand -hex 24)"
# The image must hold the `server` and `worker` binaries (cargo build --release) in
# /usr/local/bin; tests/tests/e2e/k8s.rs checks these files parse and name the right flags.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: sweep-db
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 20Gi
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: sweep-coordinator
  labels: {app: sweep-coordinator}
spec:
  replicas: 1
  serviceName: sweep-coordinator
  selector:
    matchLabels: {app: sweep-coordinator}
  template:
    metadata:
      labels: {app: sweep-coordinator}
    spec:
      containers:
        - name: server
          image: sweep:latest
          command: ["/usr/local/bin/server"]
          # A non-loopback address requires the token; it comes from the Secret through
          # SWEEP_TOKEN, never on the command line.
          args: ["--db", "/data/sweeps.sqlite", "--listen", "0.0.0.0:8080"]
          env:
            - name: SWEEP_TOKEN
              valueFrom:
                secretKeyRef: {name: sweep-token, key: token}
          ports:
            - {name: http, containerPort: 8080}
          volumeMounts:
            - {name: db, mountPath: /data}
          readinessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            initialDelaySeconds: 10
            periodSeconds: 20
            failureThreshold: 3
          resources:
            requests: {cpu: "1", memory: 1Gi}
      volumes:
        - name: db
          persistentVolumeClaim: {claimName: sweep-db}
---
apiVersion: v1
kind: Service
metadata:
  name: sweep-coordinator
spec:
  selector: {app: sweep-coordinator}
  ports:
    - {name: http, port: 8080, targetPort: http}
