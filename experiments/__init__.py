"""The virtual-time harness and the paper's experiments (coming in issues 3 and 4)."""
