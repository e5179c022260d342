{{- if .Values.server.enabled }}
apiVersion: v1
kind: ConfigMap
metadata:
  name: {{ include "crownsmith.fullname" . }}
  labels:
    {{- include "crownsmith.labels" . | nindent 4 }}
data:
  crownsmith.toml: |
    # crownsmith serve configuration (keys: crates/server/crownsmith.example.toml).
    listen = "0.0.0.0:{{ int .Values.ports.grpc }}"
    metrics_listen = "0.0.0.0:{{ int .Values.ports.metrics }}"
    model = "{{ include "crownsmith.modelDir" . }}"
    sessions = {{ int .Values.config.sessions }}
    intra_threads = {{ int .Values.config.intraThreads }}
    max_concurrent = {{ int .Values.config.maxConcurrent }}
    max_queue = {{ int .Values.config.maxQueue }}
    max_message_bytes = {{ mul (int .Values.config.maxMessageMiB) 1048576 }}
    request_timeout_s = {{ float64 .Values.config.requestTimeoutS | printf "%.1f" }}
    drain_timeout_s = {{ float64 .Values.config.drainTimeoutS | printf "%.1f" }}
    max_mesh_vertices = {{ int .Values.config.maxMeshVertices }}
    max_mesh_faces = {{ int .Values.config.maxMeshFaces }}
{{- end }}
