# Values of the crownsmith chart. deploy/README.md explains every setting and the sizing.

image:
  repository: registry.example.com/crownsmith
  tag: "0.1.0"
  pullPolicy: IfNotPresent
imagePullSecrets: []

# The gRPC service (Deployment, Service, HPA, PDB, ConfigMap); false for a batch-only release.
server:
  enabled: true

# Server replicas when the HPA is off (with the HPA on, it owns the replica count).
replicaCount: 2

# The server's TOML config (ConfigMap, mounted at /etc/crownsmith/crownsmith.toml).
# Listen addresses and the model path are set by the chart.
config:
  sessions: 2              # ONNX Runtime sessions (parallel inferences)
  intraThreads: 1          # intra-op threads per session
  maxConcurrent: 2         # requests processed at once per pod (= CPU request in cores)
  maxQueue: 16             # waiting requests per pod; one more gets RESOURCE_EXHAUSTED
  maxMessageMiB: 64        # largest gRPC message, both directions
  requestTimeoutS: 60      # server-side limit without a client deadline
  drainTimeoutS: 30        # after SIGTERM: in-flight requests may finish for this long
  maxMeshVertices: 5000000
  maxMeshFaces: 10000000

# Logging: filter and JSON lines (for log collectors).
log:
  level: info
  json: true

ports:
  grpc: 50051
  metrics: 9090

# The model. source: image = the model baked into the image (/opt/crownsmith/models/default);
# pvc = a directory on a PersistentVolumeClaim; initImage = an init container copies the model
# out of a small model image into an emptyDir. pvc and initImage upgrade the model without a new
# server image (see deploy/README.md "Rolling model upgrade").
model:
  source: image
  # A label for the model in use; changing it rolls the pods (pod annotation), e.g. after
  # replacing the files on the PVC.
  revision: "default-2.0.0"
  pvc:
    claimName: crownsmith-models
    subPath: default       # directory on the claim with manifest.json + model.onnx
  initImage:
    image: registry.example.com/crownsmith-model:2.0.0
    path: /model           # directory in that image with manifest.json + model.onnx

# Optional TLS and bearer-token authentication (Secrets created outside the chart).
# Wired to crownsmith serve's CROWNSMITH_TLS_CERT/_KEY and CROWNSMITH_AUTH_TOKEN_FILE; with auth on,
# the health service stays open (CROWNSMITH_AUTH_EXEMPT_HEALTH) so the probes work.
tls:
  enabled: false
  secretName: crownsmith-tls        # kubernetes.io/tls: tls.crt, tls.key
auth:
  enabled: false
  secretName: crownsmith-token      # key "token": the bearer token clients send
  secretKey: token

# Sized from the measured numbers in deploy/README.md "Sizing": idle RSS + maxConcurrent ×
# per-request memory, with headroom; CPU request = maxConcurrent cores.
resources:
  requests:
    cpu: "2"
    memory: 512Mi
  limits:
    memory: 1Gi

probes:
  startup:
    periodSeconds: 1
    failureThreshold: 60   # the model loads and warms in ~1-3 s; 60 s for slow nodes
  readiness:
    periodSeconds: 5
    failureThreshold: 2
  liveness:
    periodSeconds: 10
    failureThreshold: 3
    timeoutSeconds: 5

# Seconds between SIGTERM being due and SIGTERM being sent, so endpoints/DNS drop the pod first.
preStopSleepSeconds: 5

service:
  # Headless (clusterIP: None): DNS returns every ready pod, gRPC clients balance per request
  # over them (dns:/// + round_robin). false = a ClusterIP Service (for a mesh / L7 proxy).
  headless: true
  annotations: {}

autoscaling:
  enabled: true
  minReplicas: 2
  maxReplicas: 10
  targetCPUUtilizationPercentage: 70

podDisruptionBudget:
  enabled: true
  maxUnavailable: 1

podAnnotations:
  prometheus.io/scrape: "true"
  prometheus.io/port: "9090"
  prometheus.io/path: /metrics

nodeSelector: {}
tolerations: []
affinity: {}

# A batch of case folders as a Kubernetes Indexed Job: pod i runs
# `crownsmith batch --shard i/shards` and writes results/shard-<i>/ (crowns + report.json/csv).
batch:
  enabled: false
  name: batch
  shards: 10               # completions: the case list is split into this many shards
  parallelism: 4           # pods at once
  jobs: 2                  # cases in parallel inside one pod (= its CPU request)
  backoffLimitPerIndex: 2  # retries of one failed shard; a retry resumes where it stopped
  activeDeadlineSeconds: 86400
  ttlSecondsAfterFinished: 604800
  casesClaim: crownsmith-cases        # PVC with the case folders (read-only)
  casesSubPath: ""
  resultsClaim: crownsmith-results    # PVC (ReadWriteMany) for the results
  resultsSubPath: ""
  extraArgs: []            # e.g. ["--res", "128", "--retry-failed"]
  resources:
    requests:
      cpu: "2"
      memory: 768Mi
    limits:
      memory: 1536Mi
