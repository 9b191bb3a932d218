# drillid workers as a Kubernetes Job in the work-queue pattern: `parallelism` pods pull
# batches from the coordinator; each exits 0 once the coordinator has no active job
# (--exit-when-idle), and the Job completes when they all have. Apply it after the
# job(s) were submitted. A deleted or evicted pod gets SIGTERM and drains within
# terminationGracePeriodSeconds (make it longer than one batch); a pod lost with its
# node leaves a lease that expires and is offered again.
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
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
      containers:
        - name: worker
          image: drillid:0.1.0
          args: ["worker", "--coordinator", "http://drillid-coordinator:8080", "--threads", "4",
                 "--death-timeout", "300", "--exit-when-idle", "--log-json"]
          env:
            - name: DRILLID_WORKER_TOKEN
              valueFrom: {secretKeyRef: {name: drillid-tokens, key: worker-token}}
          resources:
            requests: {cpu: "4", memory: 2Gi}
            limits: {cpu: "4", memory: 4Gi}
