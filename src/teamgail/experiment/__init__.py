"""Experiments: building runs from configs, running and resuming them, showcases and sweeps."""
