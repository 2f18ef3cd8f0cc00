# The evaluator (`tat eval`): plays the latest weights and reports their score; its results
# and the kept weights (best and every 10th) live on its own volume.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: evaluator
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: evaluator
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 5Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: evaluator
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: evaluator
spec:
  replicas: 1
  strategy:
    type: Recreate  # one evaluator at a time on its volume
  selector:
    matchLabels:
      app.kubernetes.io/name: tat
      app.kubernetes.io/component: evaluator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: tat
        app.kubernetes.io/component: evaluator
    spec:
      automountServiceAccountToken: false
      shareProcessNamespace: true  # SIGTERM and zombie reaping: see router.yaml
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: evaluator
          image: tat:0.1.0
          args: ["eval"]
          env:
            - name: TAT_CREDENTIALS  # its role's password (the Secret tat-access)
              value: /data/credentials/credentials
            - name: TAT_CONNECT
              valueFrom: {configMapKeyRef: {name: tat-settings, key: TAT_CONNECT}}
            - name: TAT_TLS_CA  # the run's CA, which signed the router's certificate (the ConfigMap tat-ca)
              value: /data/ca/ca.pem
            - name: TAT_RUN
              valueFrom: {configMapKeyRef: {name: tat-settings, key: TAT_RUN}}
            - name: TAT_ALIVE_FILE
              value: /tmp/tat-alive
            - name: TAT_MAX_TIME
              value: "1000.0"
            - name: TAT_EPISODES
              value: "50"
            - name: TAT_STORE
              value: /data/eval
            - name: TAT_WEIGHTS_KEY
              value: /data/weights-key/weights.pub
          volumeMounts:
            - name: ca
              mountPath: /data/ca
              readOnly: true
            - name: access
              mountPath: /data/credentials
              readOnly: true
            - name: data
              mountPath: /data/eval
            - name: weights-key
              mountPath: /data/weights-key
              readOnly: true
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          # No port of its own: see replay.yaml.
          readinessProbe:
            exec: {command: ["tat-healthcheck", "alive", "/tmp/tat-alive", "120"]}
            periodSeconds: 10
            timeoutSeconds: 5
          livenessProbe:
            exec: {command: ["tat-healthcheck", "alive", "/tmp/tat-alive", "120"]}
            initialDelaySeconds: 30
            periodSeconds: 30
            timeoutSeconds: 5
            failureThreshold: 10
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: ["ALL"]}
      volumes:
        # The CA certificate clients check the router's with (public; `make k8s-secrets` makes it).
        - name: ca
          configMap:
            name: tat-ca
        # Only its role's secret of tat-access (deploy/README.md, "Access control").
        - name: access
          secret:
            secretName: tat-access
            items:
              - {key: evaluator.secret, path: credentials}
        - name: data
          persistentVolumeClaim:
            claimName: evaluator
        # Only the public key of the Secret tat-weights: weights it does not verify are refused.
        - name: weights-key
          secret:
            secretName: tat-weights
            items:
              - {key: weights.pub, path: weights.pub}
