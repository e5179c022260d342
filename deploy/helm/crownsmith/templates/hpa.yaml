{{- if and .Values.server.enabled .Values.autoscaling.enabled }}
# Scales on CPU: one request keeps about one core busy, so CPU utilisation of the requested
# cores (= maxConcurrent) tracks the in-flight load. deploy/README.md shows an in-flight variant.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: {{ include "crownsmith.fullname" . }}
  labels:
    {{- include "crownsmith.labels" . | nindent 4 }}
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: {{ include "crownsmith.fullname" . }}
  minReplicas: {{ .Values.autoscaling.minReplicas }}
  maxReplicas: {{ .Values.autoscaling.maxReplicas }}
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: {{ .Values.autoscaling.targetCPUUtilizationPercentage }}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
{{- end }}
