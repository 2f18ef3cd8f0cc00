# Self-play actors (`tat actor`). Each pod starts its own tat-server inside its container
# and takes its id from its hostname, the pod name, so replicas never collide:
# `kubectl -n tat scale deploy/actor --replicas=32` is all scaling takes.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: actor
spec:
  replicas: 8
  selector:
    matchLabels:
      app.kubernetes.io/name: tat
      app.kubernetes.io/component: actor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: tat
        app.kubernetes.io/component: actor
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
        - name: actor
          image: tat:0.1.0
          args: ["actor"]
          env:
            - name: TAT_CREDENTIALS  # its role's password (the Secret tat-access)
              value: /data/credentials/credentials
            - name: TAT_CONNECT
              valueFrom: {configMapKeyRef: {name: tat-settings, key: TAT_CONNECT}}
            - name: TAT_RUN
              valueFrom: {configMapKeyRef: {name: tat-settings, key: TAT_RUN}}
            - name: TAT_ALIVE_FILE
              value: /tmp/tat-alive
            - name: TAT_AGENT
              valueFrom: {configMapKeyRef: {name: tat-settings, key: TAT_AGENT}}
            - name: TAT_GAMES
              value: "16"
            - name: TAT_NODES
              value: "64"
            - name: TAT_ROLLOUT_WEIGHT
              value: "0.5"
            - name: TAT_ROLLOUT_POLICY
              value: "0"
            - name: TAT_ROOT_SELECTION
              value: "gumbel"
            - name: TAT_FAST_FRACTION
              value: "0.0"
            - name: TAT_FAST_NODES
              value: "50"
            - name: TAT_FORCED_PLAYOUTS
              value: "0.0"
            - name: TAT_GRAPH_SEARCH
              value: "false"
            - name: TAT_REANALYSE
              value: "0.0"
            - name: TAT_MAX_TIME
              value: "1000.0"
            - name: TAT_SPOOL
              value: /data/spool
            - name: TAT_WEIGHTS_KEY
              value: /data/weights-key/weights.pub
          # The spool outlives a crash of the container (the pod keeps an emptyDir), not the
          # pod: for spools that survive rescheduling, run actors as a StatefulSet with a claim.
          volumeMounts:
            - name: access
              mountPath: /data/credentials
              readOnly: true
            - name: spool
              mountPath: /data/spool
            - name: weights-key
              mountPath: /data/weights-key
              readOnly: true
          # Requests sized for K=16 games (tat run's default): the search, batched inference and the simulator.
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
        # Only its role's secret of tat-access (deploy/README.md, "Access control").
        - name: access
          secret:
            secretName: tat-access
            items:
              - {key: actor.secret, path: credentials}
        - name: spool
          emptyDir: {}
        # Only the public key of the Secret tat-weights: weights it does not verify are refused.
        - name: weights-key
          secret:
            secretName: tat-weights
            items:
              - {key: weights.pub, path: weights.pub}
