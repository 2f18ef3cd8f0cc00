# Access control on the bus (deploy/README.md, "Access control"): every service logs in with
# its role's password and the router applies the ACL. The passwords live in the Secret
# `tat-access`, made from the files of `tat access init` (never committed):
#
#   tat access init deploy/access --run default --for-containers
#   kubectl -n tat create secret generic tat-access --from-file=deploy/access/acl.json \
#     --from-file=deploy/access/users --from-file=deploy/access/learner.secret \
#     --from-file=deploy/access/actor.secret --from-file=deploy/access/replay.secret \
#     --from-file=deploy/access/evaluator.secret --from-file=deploy/access/observer.secret
#
# (never the whole folder: ca.key and router.key must not reach the cluster's Secret)
#   kubectl apply -k deploy/k8s-secure          # = deploy/k8s with this component
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component

patches:
  - path: router.yaml
  - path: replay.yaml
  - path: learner.yaml
  - path: evaluator.yaml
  - path: actor.yaml
