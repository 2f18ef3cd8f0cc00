"""The message kernel every service shares: the wire format (`wire`), the message schemas
(`schemas`), the zenoh keys, sessions and publishing helpers (`session`), and a service's
lifecycle (`lifecycle`: logging, signals, TensorFlow's quiet import)."""
