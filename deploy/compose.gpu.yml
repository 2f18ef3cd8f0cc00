# The learner on a GPU: an override of docker-compose.yml (deploy/README.md, "A learner on a GPU").
#
#   docker compose -f docker-compose.yml -f deploy/compose.gpu.yml up --build -d
#
# Needs the NVIDIA driver and the NVIDIA Container Toolkit on the Docker host. Only the learner
# changes: it gets the image built with TF_VARIANT=gpu (tensorflow with the CUDA wheels), one
# GPU reserved for it, and asks for one (TAT_ACCELERATOR=gpu), so a host without a usable GPU
# stops it with one line in its log instead of letting it train on the CPU unnoticed. The
# other services keep the CPU image. Paths are the first file's: run it from the repository root.
services:
  learner:
    image: ${TAT_GPU_IMAGE:-tat:0.1.0-gpu}
    build:
      context: .
      dockerfile: deploy/Dockerfile
      args:
        TF_VARIANT: gpu
    environment:
      # `tat learner`'s device settings (tat/learner/device.py): auto resolves on the GPU to
      # mixed precision on compute capability >= 7.0, XLA, and a batch of 512.
      TAT_ACCELERATOR: ${TAT_ACCELERATOR:-gpu}
      TAT_MIXED_PRECISION: ${TAT_MIXED_PRECISION:-auto}
      TAT_XLA: ${TAT_XLA:-auto}
      TAT_BATCH_SIZE: ${TAT_BATCH_SIZE:-auto}
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
