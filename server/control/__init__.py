"""Path-tracking control: the quadratic-curve controller and its look-ahead (paper II.B)."""
