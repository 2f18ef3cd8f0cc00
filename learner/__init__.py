"""The learner (losses, schedules, checkpoints, weights broadcast) and the greedy evaluator of §8.3."""
