"""Classical baselines (no torch)."""
