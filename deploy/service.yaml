# The emoface service behind an autoscaler (issue 22):
#
#   kubectl apply -f deploy/service.yaml
#
# - /health is liveness (the process answers); /ready is readiness: false while the model loads and
#   from SIGTERM on, while the pod drains, so the Service stops sending it work before it stops.
# - /metrics is Prometheus' text format; the annotations below are what Prometheus' usual
#   kubernetes-pods scrape configuration reads.
# - terminationGracePeriodSeconds covers --drain-s, --header-timeout-s and --request-timeout-s and a
#   live session's 5 s close handshake, so that what is in flight at SIGTERM finishes (the server waits
#   that long for it; live sessions get their last frames and a 1001 close at the end of the drain).
# - Each pod holds --max-jobs clips at once and --max-sessions live sessions (more get 503, which the
#   clients retry on another pod); the README's "At scale" gives what a pod of N cores holds.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: emoface
  labels:
    app.kubernetes.io/name: emoface
    app.kubernetes.io/component: server
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: emoface
      app.kubernetes.io/component: server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: emoface
        app.kubernetes.io/component: server
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 150
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
      containers:
        - name: emoface
          image: emoface:0.1.0
          args: ["serve", "--addr", "0.0.0.0:8080", "--max-jobs", "4", "--request-timeout-s", "120", "--drain-s", "10"]
          ports:
            - name: http
              containerPort: 8080
          readinessProbe:
            httpGet:
              path: /ready
              port: http
            periodSeconds: 2
            failureThreshold: 1
          livenessProbe:
            httpGet:
              path: /health
              port: http
            periodSeconds: 10
            failureThreshold: 3
          startupProbe:
            # Loading a checkpoint takes seconds; the weights-free engine starts at once.
            httpGet:
              path: /health
              port: http
            periodSeconds: 1
            failureThreshold: 60
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 3Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
---
apiVersion: v1
kind: Service
metadata:
  name: emoface
  labels:
    app.kubernetes.io/name: emoface
spec:
  selector:
    app.kubernetes.io/name: emoface
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 80
      targetPort: http
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: emoface
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: emoface
  minReplicas: 2
  maxReplicas: 50
  metrics:
    # Animation is CPU-bound: a pod near its cores is near its --max-jobs.
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      # Live sessions last minutes; do not take pods away from under them at the first quiet minute.
      stabilizationWindowSeconds: 600
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
