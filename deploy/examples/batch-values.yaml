# A batch-only release: 20 shards of the case folders on the claim crownsmith-cases, 5 pods at
# once, the model from the claim crownsmith-models (directory default/), results on
# crownsmith-results. helm install lab-night deploy/helm/crownsmith -f deploy/examples/batch-values.yaml
server:
  enabled: false
model:
  source: pvc
  revision: "default-2.0.0"
  pvc:
    claimName: crownsmith-models
    subPath: default
batch:
  enabled: true
  name: batch
  shards: 20
  parallelism: 5
  jobs: 2
  casesClaim: crownsmith-cases
  resultsClaim: crownsmith-results
  extraArgs: ["--res", "128"]
