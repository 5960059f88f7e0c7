"""Training: checkpoints, logs, profiles, and the training loops of each network."""
