# kubectl apply -k deploy/k8s    (kustomize is built into kubectl)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization

namespace: tat

# One place for the image: `kustomize edit set image tat=registry.example.org/tat:0.1.1`
# (or edit here) points every workload at your registry's copy.
images:
  - name: tat
    newName: tat
    newTag: "0.1.0"

labels:
  - pairs:
      app.kubernetes.io/part-of: tat
    includeTemplates: true

resources:
  - namespace.yaml
  - configmap.yaml
  - credentials.yaml
  - router.yaml
  - replay.yaml
  - learner.yaml
  - evaluator.yaml
  - actor.yaml
