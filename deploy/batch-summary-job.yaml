# After deploy/batch-job.yaml completes: join the shards' summaries (batch-summary-<i>-of-<n>.json) into
# /data/out/batch-summary.json and print it; the Job fails when a shard's summary is missing or any
# item failed, so `kubectl wait` on it tells whether the whole batch is done.
apiVersion: batch/v1
kind: Job
metadata:
  name: emoface-batch-summary
  labels:
    app.kubernetes.io/name: emoface
    app.kubernetes.io/component: batch-summary
spec:
  backoffLimit: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: emoface
        app.kubernetes.io/component: batch-summary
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
          args: ["batch-summary", "/data/out"]
          resources:
            requests:
              cpu: 100m
              memory: 128Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: emoface-data
