# The learner on a GPU: deploy/k8s with one change to the learner (deploy/README.md, "A learner
# on a GPU").   kubectl apply -k deploy/k8s-gpu
#
# Needs nodes with an NVIDIA GPU and the NVIDIA device plugin (it advertises nvidia.com/gpu).
# Every other workload runs the base's CPU image as it is.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization

resources:
  - ../k8s

# The GPU image (`docker build --build-arg TF_VARIANT=gpu`), for the learner alone: the patch
# names it tat-gpu, and this is where it points at your registry's copy
# (`kustomize edit set image tat-gpu=registry.example.org/tat:0.1.1-gpu`).
images:
  - name: tat-gpu
    newName: tat
    newTag: "0.1.0-gpu"

patches:
  - path: learner-gpu.yaml
