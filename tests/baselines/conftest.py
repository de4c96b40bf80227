"""Shared fixtures: a camera and the rendered shore plug (hvnet.data.render)."""

import numpy as np
import pytest

from hvnet.baselines.lv.sim import PlugScene

CAMERA_K = np.array([[615.0, 0.0, 319.5], [0.0, 615.0, 239.5], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="session")
def K() -> np.ndarray:
    """A RealSense-like camera, fx = fy (what L–V assumes)."""
    return CAMERA_K.copy()


@pytest.fixture(scope="session")
def plug_scene() -> PlugScene:
    return PlugScene(CAMERA_K, 640, 480, backend="auto")


@pytest.fixture(scope="session")
def grey_background() -> np.ndarray:
    return np.full((480, 640, 3), 60, np.uint8)
