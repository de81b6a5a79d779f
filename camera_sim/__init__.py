"""The simulated overhead camera: scene rendering and the capture loop that streams frames."""
