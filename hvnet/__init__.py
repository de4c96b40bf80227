"""hvnet: keypoint pose networks (HVNet, PVNet) for 6D pose estimation.

Importing this package must stay cheap: no torch, no hydra (docs/ARCHITECTURE.md §2).
Conventions (units, frames, shapes) are the table in README.md "Conventions".
"""

__version__ = "0.1.0"
