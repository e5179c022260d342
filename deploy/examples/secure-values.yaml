# The service with TLS and a bearer token (Secrets made beforehand), the model copied from a
# model image by an init container, a ClusterIP Service for a mesh / L7 proxy, fixed replicas.
#   kubectl create secret tls crownsmith-tls --cert=server.crt --key=server.key
#   kubectl create secret generic crownsmith-token --from-file=token=./token
tls:
  enabled: true
  secretName: crownsmith-tls
auth:
  enabled: true
  secretName: crownsmith-token
model:
  source: initImage
  revision: "default-2.0.0"
  initImage:
    image: registry.example.com/crownsmith-model:2.0.0
    path: /model
service:
  headless: false
autoscaling:
  enabled: false
replicaCount: 3
