"""Seed 000's L–V beacon solver and its corner baselines C–H, C–IPPE, C–EPnP (numpy + OpenCV)."""
