"""The ``"egl"`` render backend: OpenGL 3.3 through moderngl on a headless EGL context.

Mesa's llvmpipe on a CPU-only machine, a GPU driver where there is one.  The
projection matrix (:func:`~hvnet.data.render.base.gl_projection_matrix`) is built from
K so that GL's pixel-centre sampling falls exactly on the OpenCV pixel centres (GL
window ``x_w = x + 0.5``, ``y_w = y + 0.5``: framebuffer row j is image row j, no
flip), and depth is the interpolated camera-frame z written to a float32 colour
attachment (not the non-linear depth buffer).  Needs ``pip install moderngl`` and, on
Debian/Ubuntu, the EGL loader, the GL loader that glcontext opens, Mesa's EGL vendor
library (``libEGL_mesa.so.0``) and Mesa's DRI drivers (``swrast_dri.so``, llvmpipe)::

    apt-get install -y libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri

The GL context is created lazily, once per process, and is guarded by a lock
(threads take turns).  The cache is keyed by ``os.getpid()``, so a context is never
shared across a ``fork``: a child forked *before* its parent touched EGL (e.g. a
DataLoader worker of a process that did not render) creates its own on first use.  A
child forked *after* its parent created a context cannot use EGL at all (llvmpipe's
rasteriser threads do not survive ``fork()``; measured: rendering in such a child
hangs in ``glReadPixels``): there :meth:`EglBackend.available` is False, ``"auto"``
falls back to numpy and ``"egl"`` raises RuntimeError — render only after forking, or
use the ``spawn`` / ``forkserver`` start method.  Before the context is created,
triton is imported where it is installed (see :func:`load_llvm_users_first`).
Per-mesh GPU buffers are cached by ``id(mesh)`` with a weak reference
(:class:`~hvnet.data.render.base.MeshCache`).

moderngl is imported lazily: importing this module needs numpy only.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict

import numpy as np

from hvnet.data.io.mesh import Mesh
from hvnet.data.render.base import MeshCache, PosedMesh, RenderBackend, gl_projection_matrix, unit_normals

__all__ = ["EGL_APT_PACKAGES", "EglBackend", "load_llvm_users_first", "egl_unavailable_reason"]

#: The Debian/Ubuntu packages the EGL backend needs (see the module docstring).
EGL_APT_PACKAGES = "libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri"

# Framebuffer sizes kept alive in the GL cache.
_MAX_FBOS = 4


_VERTEX_SHADER = """
#version 330
uniform mat3 R;
uniform vec3 t;
uniform mat4 proj;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_color;
void main() {
    vec3 p = R * in_pos + t;
    v_pos = p;
    v_normal = R * in_normal;
    v_color = in_color;
    gl_Position = proj * vec4(p, 1.0);
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform vec3 base_color;
uniform int use_vertex_color;
uniform int shading;
uniform int point_light;
uniform vec3 light_vec;
uniform vec3 light_color;
uniform float ambient;
uniform float diffuse;
uniform float specular;
uniform float shininess;
uniform float instance_id;
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_color;
layout(location = 0) out vec4 out_rgb;
layout(location = 1) out float out_z;
layout(location = 2) out float out_id;
void main() {
    vec3 c = use_vertex_color == 1 ? v_color : base_color;
    if (shading == 1) {
        vec3 V = normalize(-v_pos);
        float nl = length(v_normal);
        vec3 N = nl > 1e-12 ? v_normal / nl : V;
        if (dot(N, V) < 0.0) N = -N;
        vec3 L = light_vec;
        if (point_light == 1) L = normalize(light_vec - v_pos);
        float ndl = max(dot(N, L), 0.0);
        vec3 Hv = L + V;
        vec3 H = Hv / max(length(Hv), 1e-12);
        float spec = ndl > 0.0 ? pow(max(dot(N, H), 0.0), shininess) : 0.0;
        c = c * (ambient + diffuse * ndl) * light_color + specular * spec * light_color;
    }
    out_rgb = vec4(clamp(c, 0.0, 1.0), 1.0);
    out_z = v_pos.z;
    out_id = instance_id;
}
"""


class _GLState:
    """One process's GL context, program, per-mesh buffers and framebuffers."""

    def __init__(self):
        import moderngl  # lazy: the numpy backend and `import hvnet.data.render` never need it

        self.mgl = moderngl
        self.ctx = moderngl.create_context(standalone=True, backend="egl", require=330)
        self.lock = threading.RLock()
        self.prog = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        self.fbos: OrderedDict = OrderedDict()
        self.meshes = MeshCache(self._upload, on_drop=self._release_mesh)
        self.max_size = int(self.ctx.info.get("GL_MAX_RENDERBUFFER_SIZE", 4096))
        self.renderer = str(self.ctx.info.get("GL_RENDERER", "?"))

    def _upload(self, mesh: Mesh):
        center = 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0))
        normals = unit_normals(mesh)
        colors = np.zeros_like(normals) if mesh.colors is None else mesh.colors / 255.0
        data = np.hstack([mesh.vertices - center, normals, colors]).astype("f4")
        vbo = self.ctx.buffer(data.tobytes())
        ibo = self.ctx.buffer(mesh.faces.astype("i4").tobytes())
        vao = self.ctx.vertex_array(
            self.prog, [(vbo, "3f 3f 3f", "in_pos", "in_normal", "in_color")], index_buffer=ibo, index_element_size=4
        )
        return vao, vbo, ibo, center

    @staticmethod
    def _release_mesh(value) -> None:
        for obj in value[:3]:
            obj.release()

    def framebuffer(self, width: int, height: int):
        key = (width, height)
        if key in self.fbos:
            self.fbos.move_to_end(key)
            return self.fbos[key]
        if width > self.max_size or height > self.max_size:
            raise ValueError(f"width, height: {width}×{height} exceeds the GL limit {self.max_size} px")
        ctx = self.ctx
        # Colour as RGBA8 (GL rounds to nearest, as the numpy backend does), camera z and
        # instance id as float32; a depth buffer only for the depth test.
        rgb = ctx.renderbuffer((width, height), 4, dtype="f1")
        z = ctx.renderbuffer((width, height), 1, dtype="f4")
        ident = ctx.renderbuffer((width, height), 1, dtype="f4")
        depth = ctx.depth_renderbuffer((width, height))
        fbo = ctx.framebuffer(color_attachments=[rgb, z, ident], depth_attachment=depth)
        self.fbos[key] = (fbo, rgb, z, ident, depth)
        while len(self.fbos) > _MAX_FBOS:
            _, old = self.fbos.popitem(last=False)
            for obj in old:
                obj.release()
        return self.fbos[key]


_GL: dict[int, _GLState | str] = {}  # pid -> state, or the reason it could not be created
_GL_LOCK = threading.Lock()
# Set in a process forked (directly or not) from one that had created an EGL context.
_FORKED_AFTER_GL = False
_FORK_REASON = (
    "this process was forked from one that had already created an EGL context; the driver's state "
    "(llvmpipe's rasteriser threads) does not survive fork() and rendering would hang. Render only "
    "after forking, or start workers with the 'spawn' / 'forkserver' multiprocessing method"
)


def load_llvm_users_first() -> None:
    """Import triton (when installed, as with CUDA builds of torch) before Mesa loads
    its LLVM: the other order — an EGL/llvmpipe context first, then ``import triton``
    (which ``torch._dynamo``, ``torch.compile`` and the ONNX exporter do) — crashes
    the process with a segmentation fault (reproduced with Mesa 22.3 + triton 3.8).
    Costs one import, once per process, only where triton exists."""
    import importlib.util

    try:
        if importlib.util.find_spec("triton") is not None:
            import triton  # noqa: F401
    except Exception:  # a broken triton must not take the renderer down with it
        pass


def _gl_state(raise_error: bool) -> _GLState | None:
    global _FORKED_AFTER_GL
    pid = os.getpid()
    with _GL_LOCK:
        state = _GL.get(pid)
        if state is None:
            # Entries of a parent process (before a fork) must never be used here.
            if any(isinstance(s, _GLState) for s in _GL.values()):
                _FORKED_AFTER_GL = True
            _GL.clear()
            if _FORKED_AFTER_GL:
                state = _FORK_REASON
            else:
                load_llvm_users_first()
                try:
                    state = _GLState()
                except Exception as exc:  # ImportError, moderngl.Error, OSError from dlopen, ...
                    state = f"{type(exc).__name__}: {exc}"
            _GL[pid] = state
    if isinstance(state, str):
        if raise_error:
            if state is _FORK_REASON:
                raise RuntimeError(f"the 'egl' render backend is unavailable here: {state}; or use backend='numpy'.")
            raise RuntimeError(
                f"the 'egl' render backend is unavailable ({state}). It needs moderngl "
                f"(pip install moderngl) and a headless EGL driver; on Debian/Ubuntu: "
                f"apt-get install -y {EGL_APT_PACKAGES} . Or use backend='numpy'."
            )
        return None
    return state


def _render_gl(objects, K, width, height, light, znear, zfar):
    """objects: list of :class:`~hvnet.data.render.base.PosedMesh`; returns (rgb, depth, instance)
    as :meth:`RenderBackend.render <hvnet.data.render.base.RenderBackend.render>`."""
    state = _gl_state(raise_error=True)
    proj = gl_projection_matrix(K, width, height, znear, zfar)
    with state.lock, state.ctx as ctx:
        fbo = state.framebuffer(width, height)[0]
        fbo.use()
        ctx.disable(state.mgl.CULL_FACE | state.mgl.BLEND)
        ctx.enable(state.mgl.DEPTH_TEST)
        ctx.depth_func = "<"
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        prog = state.prog
        prog["proj"].write(proj.T.astype("f4").tobytes())
        prog["shading"].value = int(light.enabled)
        if light.enabled:
            prog["point_light"].value = int(light.position is not None)
            prog["light_vec"].value = light.position if light.position is not None else light.to_light
            prog["light_color"].value = light.color
            for name in ("ambient", "diffuse", "specular", "shininess"):
                prog[name].value = getattr(light, name)
        for i, (mesh, R, t, color01) in enumerate(objects):
            vao, _, _, center = state.meshes.get(mesh)
            prog["R"].write(R.T.astype("f4").tobytes())  # GLSL matrices are column-major
            prog["t"].value = tuple(float(v) for v in R @ center + t)
            prog["use_vertex_color"].value = int(mesh.colors is not None)
            prog["base_color"].value = tuple(float(v) for v in color01)
            prog["instance_id"].value = float(i + 1)
            vao.render(state.mgl.TRIANGLES)
        rgb = np.empty((height, width, 3), dtype=np.uint8)
        fbo.read_into(rgb, components=3, attachment=0, dtype="f1")
        depth = np.empty((height, width), dtype=np.float32)
        fbo.read_into(depth, components=1, attachment=1, dtype="f4")
        if len(objects) == 1:  # every covered pixel has z >= znear > 0 (cleared to 0)
            instance = np.where(depth > 0, 0, -1)
        else:
            ident = np.empty((height, width), dtype=np.float32)
            fbo.read_into(ident, components=1, attachment=2, dtype="f4")
            instance = np.rint(ident).astype(np.int64) - 1
    return rgb, depth, instance


def egl_unavailable_reason() -> str | None:
    """Why EGL cannot render in this process (None when it can, or when nobody tried yet)."""
    state = _GL.get(os.getpid())
    return state if isinstance(state, str) else None


class EglBackend(RenderBackend):
    """OpenGL on headless EGL (``backend="egl"``); constructing one creates this
    process's context, or raises RuntimeError naming what to install."""

    name = "egl"

    def __init__(self) -> None:
        _gl_state(raise_error=True)

    @classmethod
    def available(cls) -> bool:
        return _gl_state(raise_error=False) is not None

    def render(self, objects: list[PosedMesh], K, width, height, light, znear, zfar):
        return _render_gl(objects, K, width, height, light, znear, zfar)

    @classmethod
    def clear_cache(cls) -> None:
        state = _GL.get(os.getpid())
        if isinstance(state, _GLState):
            with state.lock, state.ctx:
                state.meshes.clear()
