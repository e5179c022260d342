{{- if .Values.server.enabled }}
apiVersion: apps/v1
kind: Deployment
metadata:
  name: {{ include "crownsmith.fullname" . }}
  labels:
    {{- include "crownsmith.labels" . | nindent 4 }}
spec:
  {{- if not .Values.autoscaling.enabled }}
  replicas: {{ .Values.replicaCount }}
  {{- end }}
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  selector:
    matchLabels:
      {{- include "crownsmith.selectorLabels" . | nindent 6 }}
  template:
    metadata:
      labels:
        {{- include "crownsmith.selectorLabels" . | nindent 8 }}
      annotations:
        # A config or model change rolls the pods.
        checksum/config: {{ include (print $.Template.BasePath "/configmap.yaml") . | sha256sum }}
        crownsmith/model-revision: {{ .Values.model.revision | quote }}
        {{- with .Values.podAnnotations }}
        {{- toYaml . | nindent 8 }}
        {{- end }}
    spec:
      {{- with .Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      automountServiceAccountToken: false
      # preStop sleep + drain timeout + 5 s margin: in-flight requests finish before SIGKILL.
      terminationGracePeriodSeconds: {{ add (int .Values.preStopSleepSeconds) (int (ceil .Values.config.drainTimeoutS)) 5 }}
      securityContext:
        {{- include "crownsmith.podSecurityContext" . | nindent 8 }}
      {{- with (include "crownsmith.modelInit" .) }}{{ . | trim | nindent 6 }}{{- end }}
      containers:
        - name: crownsmith
          image: {{ include "crownsmith.image" . }}
          imagePullPolicy: {{ .Values.image.pullPolicy }}
          args:
            - --log
            - {{ .Values.log.level | quote }}
            {{- if .Values.log.json }}
            - --log-json
            {{- end }}
            - serve
            - --config
            - /etc/crownsmith/crownsmith.toml
          env:
            # The config file sets listen/model; the image's CROWNSMITH_* defaults would override it.
            - name: CROWNSMITH_LISTEN
              value: "0.0.0.0:{{ int .Values.ports.grpc }}"
            - name: CROWNSMITH_METRICS_LISTEN
              value: "0.0.0.0:{{ int .Values.ports.metrics }}"
            - name: CROWNSMITH_MODEL
              value: {{ include "crownsmith.modelDir" . | quote }}
            {{- if .Values.tls.enabled }}
            - name: CROWNSMITH_TLS_CERT
              value: /etc/crownsmith/tls/tls.crt
            - name: CROWNSMITH_TLS_KEY
              value: /etc/crownsmith/tls/tls.key
            {{- end }}
            {{- if .Values.auth.enabled }}
            - name: CROWNSMITH_AUTH_TOKEN_FILE
              value: /etc/crownsmith/auth/{{ .Values.auth.secretKey }}
            # Kubernetes' gRPC probes cannot send the token: health answers without it.
            - name: CROWNSMITH_AUTH_EXEMPT_HEALTH
              value: "true"
            {{- end }}
          ports:
            - name: grpc
              containerPort: {{ int .Values.ports.grpc }}
              protocol: TCP
            - name: metrics
              containerPort: {{ int .Values.ports.metrics }}
              protocol: TCP
          {{- if .Values.tls.enabled }}
          # Kubernetes' gRPC probes speak plaintext only: with TLS on, probe the TCP port.
          startupProbe:
            tcpSocket:
              port: grpc
            periodSeconds: {{ .Values.probes.startup.periodSeconds }}
            failureThreshold: {{ .Values.probes.startup.failureThreshold }}
          readinessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: {{ .Values.probes.readiness.periodSeconds }}
            failureThreshold: {{ .Values.probes.readiness.failureThreshold }}
          livenessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: {{ .Values.probes.liveness.periodSeconds }}
            failureThreshold: {{ .Values.probes.liveness.failureThreshold }}
            timeoutSeconds: {{ .Values.probes.liveness.timeoutSeconds }}
          {{- else }}
          # grpc.health.v1: NOT_SERVING until the model is loaded and warm, and while draining.
          startupProbe:
            grpc:
              port: {{ int .Values.ports.grpc }}
            periodSeconds: {{ .Values.probes.startup.periodSeconds }}
            failureThreshold: {{ .Values.probes.startup.failureThreshold }}
          readinessProbe:
            grpc:
              port: {{ int .Values.ports.grpc }}
            periodSeconds: {{ .Values.probes.readiness.periodSeconds }}
            failureThreshold: {{ .Values.probes.readiness.failureThreshold }}
          livenessProbe:
            grpc:
              port: {{ int .Values.ports.grpc }}
            periodSeconds: {{ .Values.probes.liveness.periodSeconds }}
            failureThreshold: {{ .Values.probes.liveness.failureThreshold }}
            timeoutSeconds: {{ .Values.probes.liveness.timeoutSeconds }}
          {{- end }}
          {{- if gt (int .Values.preStopSleepSeconds) 0 }}
          lifecycle:
            preStop:
              exec:
                command: ["sleep", "{{ int .Values.preStopSleepSeconds }}"]
          {{- end }}
          resources:
            {{- toYaml .Values.resources | nindent 12 }}
          securityContext:
            {{- include "crownsmith.containerSecurityContext" . | nindent 12 }}
          volumeMounts:
            - name: config
              mountPath: /etc/crownsmith/crownsmith.toml
              subPath: crownsmith.toml
              readOnly: true
            - name: tmp
              mountPath: /tmp
            {{- if .Values.tls.enabled }}
            - name: tls
              mountPath: /etc/crownsmith/tls
              readOnly: true
            {{- end }}
            {{- if .Values.auth.enabled }}
            - name: auth
              mountPath: /etc/crownsmith/auth
              readOnly: true
            {{- end }}
            {{- with (include "crownsmith.modelMounts" .) }}{{ . | trim | nindent 12 }}{{- end }}
      volumes:
        - name: config
          configMap:
            name: {{ include "crownsmith.fullname" . }}
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
        {{- if .Values.tls.enabled }}
        - name: tls
          secret:
            secretName: {{ .Values.tls.secretName }}
            defaultMode: 0440
        {{- end }}
        {{- if .Values.auth.enabled }}
        - name: auth
          secret:
            secretName: {{ .Values.auth.secretName }}
            defaultMode: 0440
        {{- end }}
        {{- with (include "crownsmith.modelVolumes" .) }}{{ . | trim | nindent 8 }}{{- end }}
      {{- with .Values.nodeSelector }}
      nodeSelector:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.affinity }}
      affinity:
        {{- toYaml . | nindent 8 }}
      {{- end }}
{{- end }}
