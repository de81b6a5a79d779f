"""The virtual-time harness and the paper's experiments, with their CSV and plots."""
