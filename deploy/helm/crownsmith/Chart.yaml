apiVersion: v2
name: crownsmith
description: >-
  crownsmith dental crown generation: the gRPC service (Deployment, headless Service, HPA, PDB,
  ConfigMap) and an optional Indexed Job for batches of case folders.
type: application
version: 0.1.0
appVersion: "0.1.0"
kubeVersion: ">=1.27.0-0"
keywords: [dental, crown, grpc, onnxruntime]
