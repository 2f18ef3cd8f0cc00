# The zenoh router every other service connects to (`tat router`). One replica: a second
# router would have to be meshed with the first (`tat router --connect`) to be of any use.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: router
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: tat
      app.kubernetes.io/component: router
  template:
    metadata:
      labels:
        app.kubernetes.io/name: tat
        app.kubernetes.io/component: router
    spec:
      automountServiceAccountToken: false  # no service talks to the Kubernetes API
      # The pause container as PID 1, like compose's `init: true`: it reaps zombies (the
      # actors' tat-server children), and a `tat` without a SIGTERM handler still stops on
      # SIGTERM, which PID 1 would ignore until the grace period ends.
      shareProcessNamespace: true
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: router
          image: tat:0.1.0
          # TLS only: the pods of a cluster talk across its nodes (the certificate and key from tat-access).
          args: ["router", "--listen", "tls/0.0.0.0:7447", "--access", "/data/access"]
          # The ACL and the password dictionary of the Secret tat-access, and nothing else of it.
          volumeMounts:
            - name: access
              mountPath: /data/access
              readOnly: true
          ports:
            - name: zenoh
              containerPort: 7447
          resources:
            requests: {cpu: 250m, memory: 256Mi}
            limits: {cpu: "1", memory: 512Mi}
          readinessProbe:
            tcpSocket: {port: zenoh}
            periodSeconds: 5
          livenessProbe:
            tcpSocket: {port: zenoh}
            initialDelaySeconds: 10
            periodSeconds: 20
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: ["ALL"]}
      volumes:
        - name: access
          secret:
            secretName: tat-access
            items:
              - {key: acl.json, path: acl.json}
              - {key: users, path: users}
              - {key: router.pem, path: router.pem}
              - {key: router.key, path: router.key}
---
# In-cluster address of the router: tcp/router:7447 (the ConfigMap's TAT_CONNECT). For
# actors outside the cluster make it `type: LoadBalancer` or NodePort (deploy/README.md).
apiVersion: v1
kind: Service
metadata:
  name: router
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: router
spec:
  selector:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: router
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
---
# Only the run's own pods reach the router (and so the bus): everything else in the cluster,
# and outside it, is dropped before zenoh sees a byte. An actor outside the cluster needs a
# rule of its own here (deploy/README.md, "Across machines").
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: router
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: router
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: tat
      app.kubernetes.io/component: router
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: tat
      ports:
        - port: zenoh
