# The run's credentials, made inside the cluster at the first `kubectl apply -k` and kept after
# (`tat access cluster`, tat/cluster_secrets.py): the Secrets tat-access (the router's ACL,
# password dictionary and certificate, each service role's password), tat-actors (a password
# per actor pod, actor-0 .. actor-63), tat-weights (the learner's signing pair) and the
# ConfigMap tat-ca (the CA the pods check the router's certificate with). The workloads that
# mount them wait until they exist. Nothing is made on the operator's machine; `make
# k8s-secrets` remains for those who bring their own (deploy/README.md, "Access control").
apiVersion: v1
kind: ServiceAccount
metadata:
  name: credentials
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: credentials
automountServiceAccountToken: false  # only the Job's pod mounts its token
---
# What the Job may do, and nothing more: read, make and (for the leftovers of a making stopped
# half-way) delete the four objects by name. `create` cannot be limited to names.
apiVersion: rbac.authorization.k8s.io/v1
kind: Role
metadata:
  name: credentials
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: credentials
rules:
  - apiGroups: [""]
    resources: ["secrets"]
    resourceNames: ["tat-access", "tat-actors", "tat-weights"]
    verbs: ["get", "delete"]
  - apiGroups: [""]
    resources: ["configmaps"]
    resourceNames: ["tat-ca"]
    verbs: ["get", "delete"]
  - apiGroups: [""]
    resources: ["secrets", "configmaps"]
    verbs: ["create"]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: RoleBinding
metadata:
  name: credentials
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: credentials
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: Role
  name: credentials
subjects:
  - kind: ServiceAccount
    name: credentials
---
apiVersion: batch/v1
kind: Job
metadata:
  name: credentials
  labels:
    app.kubernetes.io/name: tat
    app.kubernetes.io/component: credentials
spec:
  backoffLimit: 10
  # Gone an hour after it succeeds, so that the next `kubectl apply -k` runs it again (it keeps
  # what it finds) and a Job's immutable template never blocks an apply.
  ttlSecondsAfterFinished: 3600
  template:
    metadata:
      labels:
        app.kubernetes.io/name: tat
        app.kubernetes.io/component: credentials
    spec:
      serviceAccountName: credentials
      automountServiceAccountToken: true  # the one pod that talks to the Kubernetes API
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: credentials
          image: tat:0.1.0
          # The router certificate is for the router Service's names; add the address of actors
          # outside the cluster here (then delete the four objects and restart every pod).
          args: ["access", "cluster", "--actors", "64",
                 "--tls-host", "router,router.tat,router.tat.svc,router.tat.svc.cluster.local"]
          env:
            - name: TAT_RUN
              valueFrom: {configMapKeyRef: {name: tat-settings, key: TAT_RUN}}
            - name: TMPDIR  # the files are made in memory, never on a node's disk
              value: /work
          volumeMounts:
            - name: work
              mountPath: /work
          resources:
            requests: {cpu: 100m, memory: 128Mi}
            limits: {cpu: 500m, memory: 256Mi}
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: ["ALL"]}
      volumes:
        - name: work
          emptyDir: {medium: Memory, sizeLimit: 16Mi}
