"""ONNX export of HVNet / PVNet for the onboard computer (tensor-only wrapper, metadata, parity, quantisation)."""
