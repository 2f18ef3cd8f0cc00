"""Replay service: durable episode store that feeds the learner."""
