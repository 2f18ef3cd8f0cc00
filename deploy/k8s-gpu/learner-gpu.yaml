# The learner's Deployment of ../k8s/learner.yaml, on a GPU: one nvidia.com/gpu (the base's CPU
# and memory stay), the GPU image, and `tat learner`'s device settings (tat/learner/device.py):
# a GPU required, so a pod that got none stops with one line in its log instead of training on
# the CPU unnoticed; auto resolves on the GPU to mixed precision on compute capability >= 7.0,
# XLA, and a batch of 512.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
spec:
  template:
    spec:
      # GPU node pools are commonly tainted so that only pods that ask for a GPU land there.
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: learner
          image: tat-gpu
          env:
            - name: TAT_ACCELERATOR
              value: gpu
            - name: TAT_MIXED_PRECISION
              value: auto
            - name: TAT_XLA
              value: auto
            - name: TAT_BATCH_SIZE
              value: auto
          resources:
            limits:
              nvidia.com/gpu: "1"
