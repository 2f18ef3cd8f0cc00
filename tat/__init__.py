"""TAT: distributed self-play on the They Are Trillions simulator."""
