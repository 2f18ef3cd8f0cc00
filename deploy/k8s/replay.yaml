# The replay buffer (`tat replay`): a StatefulSet, so its store is a volume of its own that
# follows the pod across restarts and reschedules (volumeClaimTemplates below).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: replay
spec:
  serviceName: replay
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: tat
      app.kubernetes.io/component: replay
  template:
    metadata:
      labels:
        app.kubernetes.io/name: tat
        app.kubernetes.io/component: replay
    spec:
      automountServiceAccountToken: false
      shareProcessNamespace: true  # SIGTERM and zombie reaping: see router.yaml
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001  # makes the fresh volume writable by the non-root user
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: replay
          image: tat:0.1.0
          args: ["replay"]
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
            - name: TAT_STORE
              value: /data/replay
            - name: TAT_MAX_TIME  # the actors' episode cut: longer episodes are refused
              value: "1000.0"
            - name: TAT_WEIGHTS_KEY  # reanalysed targets claim no newer weights than the learner signed
              value: /data/weights-key/weights.pub
          volumeMounts:
            - name: ca
              mountPath: /data/ca
              readOnly: true
            - name: access
              mountPath: /data/credentials
              readOnly: true
            - name: store
              mountPath: /data/replay
            - name: weights-key
              mountPath: /data/weights-key
              readOnly: true
          resources:
            requests: {cpu: 500m, memory: 2Gi}
            limits: {cpu: "2", memory: 8Gi}
          # No port of its own: ready when the router answers. Liveness allows 5 minutes
          # without it, so a router restart does not restart the replay too.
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
              - {key: replay.secret, path: credentials}
        # Only the public key of the Secret tat-weights.
        - name: weights-key
          secret:
            secretName: tat-weights
            items:
              - {key: weights.pub, path: weights.pub}
  volumeClaimTemplates:
    - metadata:
        name: store
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 50Gi
---
# The headless Service the StatefulSet's serviceName names: a stable DNS name, no virtual IP.
apiVersion: v1
kind: Service
metadata:
  name: replay
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: replay
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: replay
