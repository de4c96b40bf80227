"""The onboard runtime: numpy + OpenCV + onnxruntime only (no torch, hydra or tensorboard import)."""
