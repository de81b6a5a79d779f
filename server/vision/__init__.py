"""Early vision: the paper's two-branch edge detector and the obstacle map built from it."""
