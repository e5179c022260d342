apiVersion: v2
name: crownsmith
description: >-
  crownsmith dental crown generation: the gRPC service (Deployment, headless Service, HPA, PDB,
  ConfigMap) and an optional Indexed Job for batches of case folders.
type: application
version: 0.1.0
appVersion: "0.1.0"
kubeVersion: ">=1.29.0-0"   # gRPC probes (GA 1.27), Job backoffLimitPerIndex (beta, on by default since 1.29)
keywords: [dental, crown, grpc, onnxruntime]
