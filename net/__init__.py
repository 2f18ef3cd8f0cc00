"""The network of thesis §8.1: its architecture as data (`architecture`), the Keras model,
weights transport and compiled inference (`network`), and the receivers' side (`weights`)."""
