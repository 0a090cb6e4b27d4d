# A large manifest animated as a Kubernetes Indexed Job (issue 22).
#
#   kubectl apply -f deploy/batch-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/emoface-batch
#   kubectl apply -f deploy/batch-summary-job.yaml     # joins the shards' summaries
#
# Each pod is one shard: `--shard auto` takes its index from JOB_COMPLETION_INDEX (set by Kubernetes)
# and the shard count from JOB_COMPLETIONS, which must equal spec.completions. Items are spread over
# the shards round-robin, each item's outputs are written atomically, and items whose outputs exist are
# skipped, so a retried index goes on where its pod stopped. Every shard writes its own summary,
# batch-summary-<i>-of-<n>.json, into the shared output folder.
#
# The manifest (CSV or JSON Lines, see `emoface batch --help`) and the audio it names go on the shared
# volume before the Job starts, e.g. /data/manifest.csv with audio paths relative to it.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: emoface-data
spec:
  # Every shard reads the manifest and writes outputs at once: a ReadWriteMany class (NFS, CephFS,
  # EFS, Filestore, Azure Files).
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 200Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: emoface-batch
  labels:
    app.kubernetes.io/name: emoface
    app.kubernetes.io/component: batch
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  # A failing pod is retried with the same index, up to 3 times each; one index that keeps failing does
  # not stop the others.
  backoffLimitPerIndex: 3
  maxFailedIndexes: 16
  podFailurePolicy:
    rules:
      # Exit 1 is a bad manifest or output folder: retrying cannot help.
      - action: FailIndex
        onExitCodes:
          containerName: emoface
          operator: In
          values: [1]
      # A node drained or preempted: retry without counting it against backoffLimitPerIndex.
      - action: Ignore
        onPodConditions:
          - type: DisruptionTarget
            status: "True"
  template:
    metadata:
      labels:
        app.kubernetes.io/name: emoface
        app.kubernetes.io/component: batch
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        fsGroup: 65532
      containers:
        - name: emoface
          image: emoface:0.1.0
          args: ["batch", "/data/manifest.csv", "-o", "/data/out", "--shard", "auto", "--jobs", "4"]
          env:
            - name: JOB_COMPLETIONS
              value: "16"
          resources:
            requests:
              cpu: "4"
              memory: 2Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: emoface-data
        - name: tmp
          emptyDir: {}
