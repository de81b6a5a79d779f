"""The simulated overhead camera: scene rendering and capture (coming in issue 3)."""
