"""Training engine: the plain loop, self-describing checkpoints, distributed setup, logging."""
