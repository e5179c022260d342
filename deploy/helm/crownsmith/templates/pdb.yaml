{{- if and .Values.server.enabled .Values.podDisruptionBudget.enabled }}
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: {{ include "crownsmith.fullname" . }}
  labels:
    {{- include "crownsmith.labels" . | nindent 4 }}
spec:
  maxUnavailable: {{ .Values.podDisruptionBudget.maxUnavailable }}
  selector:
    matchLabels:
      {{- include "crownsmith.selectorLabels" . | nindent 6 }}
{{- end }}
