# drillid on Kubernetes (docs/deploy.md, "Kubernetes"): the coordinator as a 1-replica
# Deployment over SQLite on a ReadWriteOnce volume, a Service in front of it, and the
# workers as a Job in the work-queue pattern (workers-job.yaml: each pod pulls batches
# and exits 0 when no job is left).
#
# No secret is committed: create the two Secrets first (from files you made; the
# README's "Deploy" shows how to make the token files and a certificate):
#
#   kubectl create secret generic drillid-tokens \
#       --from-file=client-tokens=./client-tokens --from-file=worker-token=./worker-token
#   kubectl create secret tls drillid-tls --cert=tls.crt --key=tls.key
#   kubectl create secret generic drillid-ca --from-file=ca.crt=./ca.crt
#   kubectl apply -f deploy/kubernetes/drillid.yaml          # PVC, coordinator, Service
#   kubectl port-forward svc/drillid-coordinator 8080:8080 &
#   curl --cacert ca.crt --resolve drillid-coordinator:8080:127.0.0.1 \
#        -H "Authorization: Bearer $CLIENT_TOKEN" -H 'Content-Type: application/json' \
#        -d @examples/axial-torsional.json https://drillid-coordinator:8080/v1/jobs   # submit first …
#   kubectl apply -f deploy/kubernetes/workers-job.yaml      # … then start the workers
#
# `client-tokens` holds lines `NAME TOKEN`, `worker-token` one token; the certificate
# must name the Service (DNS:drillid-coordinator), since the workers connect to
# https://drillid-coordinator:8080 (docs/deploy.md, "Tokens and certificates"). Both
# reach the container as read-only files, never as environment variables.
#
# The image is a placeholder: build deploy/Containerfile, push it to your registry and
# replace `registry.example.com/drillid:0.1.0` here and in workers-job.yaml (e.g.
# `sed -i 's|registry.example.com/drillid:0.1.0|REGISTRY/drillid:TAG|' deploy/kubernetes/*.yaml`).
# SQLite has one writer: never run two coordinator replicas on the same volume —
# `strategy: Recreate` stops the old pod before the new one starts.
# Every container passes the Pod Security Standard "restricted": non-root, no
# privilege escalation, no capabilities, the runtime's seccomp profile, and a read-only
# root filesystem (SQLite writes to /data, its temporary files to the /tmp emptyDir).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: drillid-db
  labels: {app: drillid, component: coordinator}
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
        prometheus.io/scheme: https
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 60
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        # The volume and the Secrets' files (mode 0440) belong to this group.
        fsGroup: 65532
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: coordinator
          image: registry.example.com/drillid:0.1.0
          args: ["coordinator", "serve", "--db", "/data/drillid.sqlite", "--listen", "0.0.0.0:8080",
                 "--client-tokens", "/etc/drillid/tokens/client-tokens",
                 "--worker-token-file", "/etc/drillid/tokens/worker-token",
                 "--tls-cert", "/etc/drillid/tls/tls.crt", "--tls-key", "/etc/drillid/tls/tls.key",
                 "--lease-seconds", "120", "--log-format", "json",
                 "--max-analysis-memory-mib", "7168", "--max-database-size", "18GiB"]
          # The database stops growing (uploads answered 503, the workers retrying) at
          # 18 GiB of the 20 Gi volume, before the volume is full: the rest is for its
          # WAL (at most 64 MiB kept) and journal. Purging finished jobs frees room
          # (docs/deploy.md, "The database"). Raise both together.
          # SQLite's temporary files (a migration's one-time VACUUM copies the whole
          # database) on the volume, not in the small /tmp emptyDir.
          env:
            - {name: SQLITE_TMPDIR, value: /data}
          ports:
            - {name: https, containerPort: 8080}
          securityContext:
            runAsNonRoot: true
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
            seccompProfile: {type: RuntimeDefault}
          volumeMounts:
            - {name: db, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
            - {name: tokens, mountPath: /etc/drillid/tokens, readOnly: true}
            - {name: tls, mountPath: /etc/drillid/tls, readOnly: true}
          # Ready = the database answers (GET /readyz runs SELECT 1; 503 otherwise):
          # while it does not, the Service sends no requests here. Alive = the process
          # serves HTTP (GET /healthz queries nothing), so a slow database or a long
          # analysis never gets the pod restarted (docs/api.md, docs/deploy.md).
          readinessProbe:
            httpGet: {path: /readyz, port: https, scheme: HTTPS}
            periodSeconds: 5
            timeoutSeconds: 3
          livenessProbe:
            httpGet: {path: /healthz, port: https, scheme: HTTPS}
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 6
          # Memory (docs/deploy.md, "Memory of the coordinator"). The analysis holds every
          # stored realization of the job (R = deltas × max_realizations, up to twice that
          # with sampling.reject = "stick"), each a spectrum of n_freq f64 and ω_bit
          # decimated to n_t/10 f64, and the PCA copies the spectra. Fitted on four
          # measured runs of `coordinator local` (peak RSS, 2 000 realizations, n_freq
          # 256 / 4 096, n_t 2 000 / 10 000; at most 5 % above each):
          #   peak ≈ 35 MB + R × 8 B × (7.5 n_freq + 2 n_t/10)
          # plus up to 2 upload bodies at --max-body-mib (256 MiB) in flight. The largest
          # job shared/src/job/limits.rs admits (R = 10⁶, n_freq = 4 096, n_t = 10⁶)
          # would need ≈ 1.8 TB, which no pod has; this limit is a budget instead:
          # 8 GiB holds R × (7.5 n_freq + 0.2 n_t) ≤ 1.0 × 10⁹, e.g. 10 δ × 10 000
          # realizations at n_freq = 1 024, n_t = 10 000 (peak ≈ 7.8 GB + 0.5 GB), or the
          # README's example (10 δ × 300, n_freq = 250: ≈ 130 MB). The coordinator refuses
          # at submit (422) a job whose estimate is above --max-analysis-memory-mib (7 GiB:
          # the limit less the uploads in flight), so no job can OOM-kill it during its
          # analysis and crash-loop it at each restart. Raise both together.
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {memory: 8Gi}
      volumes:
        - name: db
          persistentVolumeClaim: {claimName: drillid-db}
        - name: tmp
          emptyDir: {sizeLimit: 1Gi}
        - name: tokens
          secret:
            secretName: drillid-tokens
            defaultMode: 0440
        - name: tls
          secret:
            secretName: drillid-tls
            defaultMode: 0440
---
apiVersion: v1
kind: Service
metadata:
  name: drillid-coordinator
  labels: {app: drillid, component: coordinator}
spec:
  selector: {app: drillid, component: coordinator}
  ports:
    - {name: https, port: 8080, targetPort: https}
