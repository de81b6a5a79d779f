"""Planning: the harmonic potential field, its guidance, and baselines."""
