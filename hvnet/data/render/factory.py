"""The render backend factory: backend names → :class:`~hvnet.data.render.base.RenderBackend`.

``"numpy"`` (:class:`~hvnet.data.render.numpy_backend.NumpyBackend`, always there),
``"egl"`` (:class:`~hvnet.data.render.gl_backend.EglBackend`, when an EGL context can be
created) and ``"auto"`` (EGL when it can, numpy otherwise).  A backend instance passes
through unchanged, so a caller may hand :func:`hvnet.data.render.render` its own.
"""

from __future__ import annotations

from hvnet.data.render.base import RenderBackend
from hvnet.data.render.gl_backend import EglBackend
from hvnet.data.render.numpy_backend import NumpyBackend

__all__ = ["BACKEND_NAMES", "BACKENDS", "create_backend", "available_backends", "clear_cache"]

#: The ``backend=`` strings of the render functions.
BACKEND_NAMES = ("auto", "egl", "numpy")

#: name → backend class, in order of preference for ``"auto"``.
BACKENDS: dict[str, type[RenderBackend]] = {"egl": EglBackend, "numpy": NumpyBackend}


def create_backend(name="auto") -> RenderBackend:
    """The backend called ``name`` (``"auto"`` | ``"egl"`` | ``"numpy"``), or ``name`` itself
    when it is a :class:`RenderBackend`.

    Raises ValueError (an unknown name) or RuntimeError (``"egl"`` where no EGL context
    can be created: the message names the packages to install).
    """
    if isinstance(name, RenderBackend):
        return name
    if name not in BACKEND_NAMES:
        raise ValueError(f"backend: expected one of {BACKEND_NAMES}, got {name!r}")
    if name == "auto":
        name = next(n for n, cls in BACKENDS.items() if cls.available())
    return BACKENDS[name]()


def available_backends() -> list[str]:
    """Backends usable in this process: ``["egl", "numpy"]`` or ``["numpy"]``."""
    return [n for n, cls in BACKENDS.items() if cls.available()]


def clear_cache() -> None:
    """Forget the cached per-mesh GPU buffers and normals (after changing a mesh in place)."""
    for cls in BACKENDS.values():
        cls.clear_cache()
