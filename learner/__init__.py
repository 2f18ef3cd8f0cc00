"""TensorFlow learner, checkpoints, weights broadcast and dashboard."""
