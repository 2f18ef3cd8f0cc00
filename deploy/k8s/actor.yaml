# Self-play actors (`tat actor`): a StatefulSet, so each pod has a stable name, actor-0 ..,
# which is its actor id, whose own password (from the Secret tat-actors, made by the Job
# credentials) lets it publish only its own episodes and hear only its own acks, and a spool
# of its own that follows it across restarts and reschedules. Each pod starts its own
# tat-server inside its container. `kubectl -n tat scale statefulset/actor --replicas=32` is
# all scaling takes (up to the 64 passwords credentials.yaml makes; a pod beyond says so in
# its init container's log and waits).
apiVersion: v1
kind: Service
metadata:
  name: actor
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: actor
spec:
  clusterIP: None  # the StatefulSet's governing Service: names only, actors have no port
  selector:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: actor
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: actor
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: actor
spec:
  serviceName: actor
  replicas: 8
  podManagementPolicy: Parallel  # actors are independent: start and scale them all at once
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
        fsGroup: 10001  # makes the fresh spool volume writable by the non-root user
        seccompProfile:
          type: RuntimeDefault
      # The pool of every actor's password is mounted here only: the init container copies the
      # pod's own into memory, and the actor's container never sees its neighbours' passwords.
      initContainers:
        - name: credential
          image: tat:0.1.0
          command:
            - sh
            - -c
            - |
              own="/data/pool/$TAT_ID.secret"
              if [ ! -f "$own" ]; then
                echo "pod $TAT_ID has no password in the Secret tat-actors: scale down, or make more (deploy/README.md)" >&2
                exit 1
              fi
              cp "$own" /data/credentials/ && echo "took the password of $TAT_ID"
          env:
            - name: TAT_ID
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          volumeMounts:
            - name: pool
              mountPath: /data/pool
              readOnly: true
            - name: credential
              mountPath: /data/credentials
          resources:
            requests: {cpu: 10m, memory: 16Mi}
            limits: {cpu: 100m, memory: 64Mi}
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: ["ALL"]}
      containers:
        - name: actor
          image: tat:0.1.0
          args: ["actor"]
          env:
            - name: TAT_ID  # actor-<ordinal>: the name of its password in the pool
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
            - name: TAT_CREDENTIALS_POOL  # its own password alone, put there by the init container
              value: /data/credentials
            - name: TAT_CONNECT
              valueFrom: {configMapKeyRef: {name: tat-settings, key: TAT_CONNECT}}
            - name: TAT_TLS_CA  # the run's CA, which signed the router's certificate (the ConfigMap tat-ca)
              value: /data/ca/ca.pem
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
          # The spool is the pod's own claim: what is unacknowledged survives a reschedule.
          volumeMounts:
            - name: ca
              mountPath: /data/ca
              readOnly: true
            - name: credential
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
        # The CA certificate clients check the router's with (public; `make k8s-secrets` makes it).
        - name: ca
          configMap:
            name: tat-ca
        # The actors' passwords only (deploy/README.md, "Access control"), none of tat-access:
        # mounted by the init container alone.
        - name: pool
          secret:
            secretName: tat-actors
        # The pod's own password, in memory.
        - name: credential
          emptyDir: {medium: Memory, sizeLimit: 1Mi}
        # Only the public key of the Secret tat-weights: weights it does not verify are refused.
        - name: weights-key
          secret:
            secretName: tat-weights
            items:
              - {key: weights.pub, path: weights.pub}
  volumeClaimTemplates:
    - metadata:
        name: spool
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 1Gi}
