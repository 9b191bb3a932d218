# drillid on Kubernetes: the coordinator as a 1-replica Deployment over SQLite on a
# ReadWriteOnce volume, a Service in front of it, and the workers as a Job in the
# work-queue pattern (each pod pulls batches and exits 0 when no job is left).
#
#   kubectl apply -f deploy/kubernetes/drillid.yaml          # Secret, PVC, coordinator, Service
#   kubectl port-forward svc/drillid-coordinator 8080:8080 &
#   curl -H "Authorization: Bearer $CLIENT_TOKEN" -d @examples/seed-axial-torsional.json \
#        http://127.0.0.1:8080/v1/jobs                        # submit first …
#   kubectl apply -f deploy/kubernetes/workers-job.yaml      # … then start the workers
#
# The image holds /usr/local/bin/coordinator and /usr/local/bin/worker
# (deploy/Containerfile). SQLite has one writer: never run two coordinator replicas on
# the same volume — `strategy: Recreate` stops the old pod before the new one starts.
---
apiVersion: v1
kind: Secret
metadata:
  name: drillid-tokens
type: Opaque
stringData:
  client-token: "change-me-client"
  worker-token: "change-me-worker"
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: drillid-db
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 20Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: drillid-coordinator
  labels: {app: drillid, component: coordinator}
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels: {app: drillid, component: coordinator}
  template:
    metadata:
      labels: {app: drillid, component: coordinator}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        fsGroup: 65532
      containers:
        - name: coordinator
          image: drillid:0.1.0
          args: ["coordinator", "serve", "--db", "/data/drillid.sqlite", "--listen", "0.0.0.0:8080",
                 "--lease-seconds", "120", "--log-format", "json"]
          env:
            - name: DRILLID_CLIENT_TOKEN
              valueFrom: {secretKeyRef: {name: drillid-tokens, key: client-token}}
            - name: DRILLID_WORKER_TOKEN
              valueFrom: {secretKeyRef: {name: drillid-tokens, key: worker-token}}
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
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {memory: 4Gi}
      volumes:
        - name: db
          persistentVolumeClaim: {claimName: drillid-db}
---
apiVersion: v1
kind: Service
metadata:
  name: drillid-coordinator
  labels: {app: drillid, component: coordinator}
spec:
  selector: {app: drillid, component: coordinator}
  ports:
    - {name: http, port: 8080, targetPort: http}
