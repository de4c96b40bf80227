"""Evaluation: numpy pose metrics (bop_toolkit style), seed-paper table statistics."""
