{{- if .Values.batch.enabled }}
{{- $shards := int .Values.batch.shards }}
# A batch of case folders split over an Indexed Job: pod i (JOB_COMPLETION_INDEX, 0 … shards-1)
# runs `crownsmith batch --shard i/shards` on the sorted case list and writes
# results/shard-<i>/cases/<case>/{crown.stl,report.json} and results/shard-<i>/report.{json,csv}.
# A retried index resumes: finished cases are kept and skipped, partial ones redone.
apiVersion: batch/v1
kind: Job
metadata:
  name: {{ include "crownsmith.fullname" . }}-{{ .Values.batch.name }}
  labels:
    {{- include "crownsmith.labels" . | nindent 4 }}
    app.kubernetes.io/component: batch
spec:
  completionMode: Indexed
  completions: {{ $shards }}
  parallelism: {{ int .Values.batch.parallelism }}
  backoffLimitPerIndex: {{ int .Values.batch.backoffLimitPerIndex }}
  activeDeadlineSeconds: {{ int .Values.batch.activeDeadlineSeconds }}
  ttlSecondsAfterFinished: {{ int .Values.batch.ttlSecondsAfterFinished }}
  template:
    metadata:
      labels:
        {{- include "crownsmith.selectorLabels" . | nindent 8 }}
        app.kubernetes.io/component: batch
      annotations:
        crownsmith/model-revision: {{ .Values.model.revision | quote }}
    spec:
      # Never: a failed pod is replaced by a new one for the same index (backoffLimitPerIndex).
      restartPolicy: Never
      automountServiceAccountToken: false
      {{- with .Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      securityContext:
        {{- include "crownsmith.podSecurityContext" . | nindent 8 }}
      {{- with (include "crownsmith.modelInit" .) }}{{ . | trim | nindent 6 }}{{- end }}
      containers:
        - name: batch
          image: {{ include "crownsmith.image" . }}
          imagePullPolicy: {{ .Values.image.pullPolicy }}
          env:
            - name: SHARD_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
            - name: CROWNSMITH_MODEL
              value: {{ include "crownsmith.modelDir" . | quote }}
          args:
            - --log
            - {{ .Values.log.level | quote }}
            {{- if .Values.log.json }}
            - --log-json
            {{- end }}
            - batch
            - --quiet
            - --cases
            - /data/cases
            - --out
            - /results/shard-$(SHARD_INDEX)
            - --shard
            - $(SHARD_INDEX)/{{ $shards }}
            - --jobs
            - {{ int .Values.batch.jobs | quote }}
            {{- range .Values.batch.extraArgs }}
            - {{ . | quote }}
            {{- end }}
          resources:
            {{- toYaml .Values.batch.resources | nindent 12 }}
          securityContext:
            {{- include "crownsmith.containerSecurityContext" . | nindent 12 }}
          volumeMounts:
            - name: cases
              mountPath: /data/cases
              {{- with .Values.batch.casesSubPath }}
              subPath: {{ . }}
              {{- end }}
              readOnly: true
            - name: results
              mountPath: /results
              {{- with .Values.batch.resultsSubPath }}
              subPath: {{ . }}
              {{- end }}
            - name: tmp
              mountPath: /tmp
            {{- with (include "crownsmith.modelMounts" .) }}{{ . | trim | nindent 12 }}{{- end }}
      volumes:
        - name: cases
          persistentVolumeClaim:
            claimName: {{ .Values.batch.casesClaim }}
            readOnly: true
        - name: results
          persistentVolumeClaim:
            claimName: {{ .Values.batch.resultsClaim }}
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
        {{- with (include "crownsmith.modelVolumes" .) }}{{ . | trim | nindent 8 }}{{- end }}
      {{- with .Values.nodeSelector }}
      nodeSelector:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
{{- end }}
