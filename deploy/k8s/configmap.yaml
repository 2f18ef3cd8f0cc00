# Settings every service must agree on, read as TAT_<FLAG> variables (the `tat` flag names).
# Pods read them at start: after a change, `kubectl -n tat rollout restart deploy,sts`.
apiVersion: v1
kind: ConfigMap
metadata:
  name: tat-settings
data:
  # --run: the name all data, checkpoints and metrics are filed under.
  TAT_RUN: default
  # --connect: the router Service of router.yaml, over TLS (the CA is the ConfigMap tat-ca).
  TAT_CONNECT: tls/router:7447
  # --agent: the learner and the actors must train and play the same agent.
  TAT_AGENT: expire
