"""The learner: losses, schedules, checkpoints and the weights broadcast."""
