# Daily backups of the coordinator's database (docs/deploy.md, "The database"), beside
# drillid.yaml:
#
#   kubectl apply -f deploy/kubernetes/backup-cronjob.yaml
#   kubectl create job --from=cronjob/drillid-backup drillid-backup-now   # one backup now
#   kubectl logs job/drillid-backup-now      # "backup: /backups/drillid-….sqlite (N bytes, integrity_check ok)"
#
# `coordinator backup --into` reads the live database in one read transaction (the
# coordinator goes on writing), checks the copy with PRAGMA integrity_check, names it by
# the time in UTC and keeps the newest 14, on a volume of their own (drillid-backups;
# take that volume off the cluster too, e.g. by your storage's snapshots, or the copies
# share the fate of the cluster).
#
# The database's volume is ReadWriteOnce: a second pod may mount it only on the node of
# the coordinator's pod, so the backup pod is scheduled there (podAffinity). Restore:
# scale the coordinator to 0, copy a backup to /data/drillid.sqlite (no -wal, no -shm
# beside it), scale back to 1; running jobs carry on from their stored realizations.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: drillid-backups
  labels: {app: drillid, component: backup}
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 50Gi
---
apiVersion: batch/v1
kind: CronJob
metadata:
  name: drillid-backup
  labels: {app: drillid, component: backup}
spec:
  schedule: "17 3 * * *"
  timeZone: Etc/UTC
  # One backup at a time; one missed by more than an hour is skipped until the next day.
  concurrencyPolicy: Forbid
  startingDeadlineSeconds: 3600
  successfulJobsHistoryLimit: 3
  failedJobsHistoryLimit: 3
  jobTemplate:
    spec:
      backoffLimit: 2
      activeDeadlineSeconds: 21600
      template:
        metadata:
          labels: {app: drillid, component: backup}
        spec:
          restartPolicy: Never
          automountServiceAccountToken: false
          securityContext:
            runAsNonRoot: true
            runAsUser: 65532
            runAsGroup: 65532
            fsGroup: 65532
            seccompProfile: {type: RuntimeDefault}
          affinity:
            podAffinity:
              requiredDuringSchedulingIgnoredDuringExecution:
                - labelSelector:
                    matchLabels: {app: drillid, component: coordinator}
                  topologyKey: kubernetes.io/hostname
          containers:
            - name: backup
              image: registry.example.com/drillid:0.1.0
              args: ["coordinator", "backup", "--db", "/data/drillid.sqlite",
                     "--into", "/backups", "--keep", "14"]
              securityContext:
                runAsNonRoot: true
                allowPrivilegeEscalation: false
                readOnlyRootFilesystem: true
                capabilities: {drop: ["ALL"]}
                seccompProfile: {type: RuntimeDefault}
              volumeMounts:
                - {name: db, mountPath: /data}
                - {name: backups, mountPath: /backups}
                - {name: tmp, mountPath: /tmp}
              resources:
                requests: {cpu: 100m, memory: 64Mi}
                limits: {memory: 512Mi}
          volumes:
            - name: db
              persistentVolumeClaim: {claimName: drillid-db}
            - name: backups
              persistentVolumeClaim: {claimName: drillid-backups}
            - name: tmp
              emptyDir: {sizeLimit: 64Mi}
