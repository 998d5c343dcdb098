"""Training engine: the step loop, checkpoints, precision and data parallelism."""
