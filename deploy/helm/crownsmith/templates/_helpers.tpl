{{/* Chart name. */}}
{{- define "crownsmith.name" -}}
{{- .Chart.Name | trunc 63 | trimSuffix "-" -}}
{{- end -}}

{{/* Release-qualified name (release name alone when it already contains the chart name). */}}
{{- define "crownsmith.fullname" -}}
{{- if contains .Chart.Name .Release.Name -}}
{{- .Release.Name | trunc 63 | trimSuffix "-" -}}
{{- else -}}
{{- printf "%s-%s" .Release.Name .Chart.Name | trunc 63 | trimSuffix "-" -}}
{{- end -}}
{{- end -}}

{{- define "crownsmith.selectorLabels" -}}
app.kubernetes.io/name: {{ include "crownsmith.name" . }}
app.kubernetes.io/instance: {{ .Release.Name }}
{{- end -}}

{{- define "crownsmith.labels" -}}
{{ include "crownsmith.selectorLabels" . }}
app.kubernetes.io/version: {{ .Chart.AppVersion | quote }}
app.kubernetes.io/managed-by: {{ .Release.Service }}
helm.sh/chart: {{ printf "%s-%s" .Chart.Name .Chart.Version }}
{{- end -}}

{{- define "crownsmith.image" -}}
{{ printf "%s:%s" .Values.image.repository .Values.image.tag }}
{{- end -}}

{{/* Directory of the model inside the container. */}}
{{- define "crownsmith.modelDir" -}}
{{- if eq .Values.model.source "image" -}}
/opt/crownsmith/models/default
{{- else if or (eq .Values.model.source "pvc") (eq .Values.model.source "initImage") -}}
/models/current
{{- else -}}
{{- fail (printf "model.source must be image, pvc or initImage, got %q" .Values.model.source) -}}
{{- end -}}
{{- end -}}

{{/* Volumes for the model (none when it is baked into the image). */}}
{{- define "crownsmith.modelVolumes" -}}
{{- if eq .Values.model.source "pvc" }}
- name: model
  persistentVolumeClaim:
    claimName: {{ .Values.model.pvc.claimName }}
    readOnly: true
{{- else if eq .Values.model.source "initImage" }}
- name: model
  emptyDir:
    sizeLimit: 256Mi
{{- end }}
{{- end -}}

{{- define "crownsmith.modelMounts" -}}
{{- if eq .Values.model.source "pvc" }}
- name: model
  mountPath: /models/current
  subPath: {{ .Values.model.pvc.subPath }}
  readOnly: true
{{- else if eq .Values.model.source "initImage" }}
- name: model
  mountPath: /models/current
  readOnly: true
{{- end }}
{{- end -}}

{{/* Init container copying the model out of a model image (model.source = initImage). */}}
{{- define "crownsmith.modelInit" -}}
{{- if eq .Values.model.source "initImage" }}
initContainers:
  - name: model
    image: {{ .Values.model.initImage.image }}
    imagePullPolicy: IfNotPresent
    command: ["cp", "-r", "{{ .Values.model.initImage.path }}/.", "/models/current/"]
    securityContext:
      {{- include "crownsmith.containerSecurityContext" . | nindent 6 }}
    volumeMounts:
      - name: model
        mountPath: /models/current
    resources:
      requests:
        cpu: 100m
        memory: 64Mi
      limits:
        memory: 128Mi
{{- end }}
{{- end -}}

{{- define "crownsmith.podSecurityContext" -}}
runAsNonRoot: true
runAsUser: 10001
runAsGroup: 10001
fsGroup: 10001
seccompProfile:
  type: RuntimeDefault
{{- end -}}

{{- define "crownsmith.containerSecurityContext" -}}
allowPrivilegeEscalation: false
readOnlyRootFilesystem: true
capabilities:
  drop: ["ALL"]
{{- end -}}
