# deploy/k8s with access control on the bus: `kubectl apply -k deploy/k8s-secure`, after
# creating the Secret tat-access (deploy/k8s/access/kustomization.yaml says how).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization

resources:
  - ../k8s

components:
  - ../k8s/access
