# gRPC uses long-lived HTTP/2 connections that carry many requests; kube-proxy balances
# connections, not requests, so behind a ClusterIP one client would stick to one pod. The
# headless Service publishes every ready pod in DNS and clients balance per request
# (grpc `dns:///<service>:50051` with the round_robin policy). Set service.headless=false to
# get a ClusterIP for a service mesh or an L7 (HTTP/2-aware) proxy that balances per request.
{{- if .Values.server.enabled }}
apiVersion: v1
kind: Service
metadata:
  name: {{ include "crownsmith.fullname" . }}
  labels:
    {{- include "crownsmith.labels" . | nindent 4 }}
  {{- with .Values.service.annotations }}
  annotations:
    {{- toYaml . | nindent 4 }}
  {{- end }}
spec:
  {{- if .Values.service.headless }}
  clusterIP: None
  {{- else }}
  type: ClusterIP
  {{- end }}
  publishNotReadyAddresses: false
  selector:
    {{- include "crownsmith.selectorLabels" . | nindent 4 }}
  ports:
    - name: grpc
      port: {{ int .Values.ports.grpc }}
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
    - name: metrics
      port: {{ int .Values.ports.metrics }}
      targetPort: metrics
      protocol: TCP
      appProtocol: http
{{- end }}
