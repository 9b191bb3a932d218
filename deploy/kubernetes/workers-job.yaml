# drillid workers as a Kubernetes Job in the work-queue pattern (docs/deploy.md,
# "Kubernetes"): `parallelism` pods pull batches from the coordinator; each exits 0 once
# the coordinator has no active job (--exit-when-idle), and the Job completes when they
# all have. Apply it after the job(s) were submitted. A deleted or evicted pod gets
# SIGTERM and drains within terminationGracePeriodSeconds (make it longer than one
# batch); a pod lost with its node leaves a lease that expires and is offered again.
#
# It needs the Secrets of drillid.yaml: the worker token (only that key of
# drillid-tokens is mounted) and the CA that signed the coordinator's certificate
# (drillid-ca), both as read-only files. The image is the placeholder of drillid.yaml.
# --threads comes from DRILLID_THREADS, set to the container's CPU limit.
apiVersion: batch/v1
kind: Job
metadata:
  name: drillid-workers
  labels: {app: drillid, component: worker}
spec:
  parallelism: 8
  # completions unset: the work-queue pattern.
  backoffLimit: 20
  template:
    metadata:
      labels: {app: drillid, component: worker}
    spec:
      restartPolicy: OnFailure
      terminationGracePeriodSeconds: 900
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        # The Secrets' files belong to this group (mode 0440), so uid 65532 reads them.
        fsGroup: 65532
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: worker
          image: registry.example.com/drillid:0.1.0
          args: ["worker", "--coordinator", "https://drillid-coordinator:8080",
                 "--token-file", "/etc/drillid/tokens/worker-token",
                 "--ca-cert", "/etc/drillid/ca/ca.crt",
                 "--death-timeout", "300", "--exit-when-idle", "--log-json"]
          env:
            - name: DRILLID_THREADS
              valueFrom:
                resourceFieldRef: {resource: limits.cpu, divisor: "1"}
          securityContext:
            runAsNonRoot: true
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
            seccompProfile: {type: RuntimeDefault}
          volumeMounts:
            - {name: tokens, mountPath: /etc/drillid/tokens, readOnly: true}
            - {name: ca, mountPath: /etc/drillid/ca, readOnly: true}
          resources:
            requests: {cpu: "4", memory: 2Gi}
            limits: {cpu: "4", memory: 4Gi}
      volumes:
        - name: tokens
          secret:
            secretName: drillid-tokens
            items:
              - {key: worker-token, path: worker-token}
            defaultMode: 0440
        - name: ca
          secret:
            secretName: drillid-ca
            defaultMode: 0444
