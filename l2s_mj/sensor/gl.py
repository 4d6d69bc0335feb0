"""Headless OpenGL backend for MuJoCo's renderer: EGL first, then OSMesa.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, so the choice has to be made
before that import: ``choose_gl_backend`` runs when ``l2s_mj.sensor`` is imported (it never
imports mujoco itself). An explicit ``MUJOCO_GL`` always wins. Probing only loads the system
libraries with ctypes (for EGL it also asks for at least one EGL device), so it is cheap.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Callable, MutableMapping

from l2s_mj.errors import L2SError

GL_BACKENDS = ("egl", "osmesa")
GL_LIBRARIES = {"egl": "libEGL.so.1", "osmesa": "libOSMesa.so.8"}
DEBIAN_PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "libosmesa6"}
# Values of MUJOCO_GL that MuJoCo accepts on Linux (``disable`` turns rendering off).
ACCEPTED_MUJOCO_GL = ("egl", "osmesa", "glfw", "glx", "disable", "disabled", "off", "false", "0",
                      "enable", "enabled", "on", "true", "1")
INSTALL_HINT = (f"install the Debian packages {DEBIAN_PACKAGES['egl']} (EGL) or "
                f"{DEBIAN_PACKAGES['osmesa']} (OSMesa)")
# Libraries that export glGetString for the context current on this thread.
_GL_STRING_LIBRARIES = {"egl": ("libOpenGL.so.0", "libGL.so.1"), "osmesa": ("libOSMesa.so.8",),
                        "glfw": ("libGL.so.1",), "glx": ("libGL.so.1",)}
_GL_RENDERER, _GL_VERSION = 0x1F01, 0x1F02


def backend_available(backend: str) -> bool:
    """Whether the system libraries of ``backend`` load (and EGL reports a device)."""
    try:
        library = ctypes.CDLL(GL_LIBRARIES[backend])
    except OSError:
        return False
    if backend != "egl":
        return hasattr(library, "OSMesaCreateContextExt")
    library.eglGetProcAddress.restype = ctypes.c_void_p
    library.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    address = library.eglGetProcAddress(b"eglQueryDevicesEXT")
    if not address:
        return False
    query_devices = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.c_void_p,
                                     ctypes.POINTER(ctypes.c_int))(address)
    count = ctypes.c_int(0)
    return bool(query_devices(0, None, ctypes.byref(count))) and count.value > 0


def select_gl_backend(environ: MutableMapping[str, str] | None = None,
                      probe: Callable[[str], bool] = backend_available) -> str:
    """Return the backend in ``MUJOCO_GL``, or pick the first working one and set it.

    Raises L2SError when ``MUJOCO_GL`` holds a value MuJoCo rejects, or when it is unset and
    neither EGL nor OSMesa works (the message names the Debian packages to install).
    """
    environ = os.environ if environ is None else environ
    chosen = environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        if chosen not in ACCEPTED_MUJOCO_GL:
            raise L2SError(f"MUJOCO_GL={chosen!r} is not a MuJoCo GL backend; use egl or osmesa")
        return chosen
    for backend in GL_BACKENDS:
        if probe(backend):
            environ["MUJOCO_GL"] = backend
            return backend
    raise L2SError(f"no headless OpenGL backend works (tried MUJOCO_GL=egl, osmesa); {INSTALL_HINT}")


def choose_gl_backend() -> None:
    """Import-time selection: set ``MUJOCO_GL`` when a backend works, stay silent otherwise.

    A missing backend is reported by ``select_gl_backend`` when a GL camera is made, so the
    ray-casting sensor keeps working on machines without GL.
    """
    try:
        select_gl_backend()
    except L2SError:
        if os.environ.get("MUJOCO_GL", "").strip():
            raise


def colour_mask(backend: str) -> Callable[[bool], None] | None:
    """``glColorMask`` of ``backend``'s GL library as ``set(writes: bool)`` for all four channels,
    or None when no library exports it. A depth image needs no colour: with colour writes off a
    software (llvmpipe) depth frame costs about 20 % less CPU time, and the depth is the same."""
    for name in _GL_STRING_LIBRARIES.get(backend, ()):
        try:
            library = ctypes.CDLL(name)
        except OSError:
            continue
        if hasattr(library, "glColorMask"):
            function = library.glColorMask
            function.restype = None
            function.argtypes = [ctypes.c_ubyte] * 4
            return lambda writes: function(*(4 * (int(bool(writes)),)))
    return None


def current_gl_strings(backend: str) -> dict[str, str]:
    """GL_RENDERER and GL_VERSION of the context current on this thread (empty when unknown)."""
    for name in _GL_STRING_LIBRARIES.get(backend, ()):
        try:
            library = ctypes.CDLL(name)
        except OSError:
            continue
        library.glGetString.restype = ctypes.c_char_p
        library.glGetString.argtypes = [ctypes.c_uint]
        renderer = library.glGetString(_GL_RENDERER)
        if renderer:
            version = library.glGetString(_GL_VERSION) or b""
            return {"GL_RENDERER": renderer.decode(), "GL_VERSION": version.decode()}
    return {"GL_RENDERER": "", "GL_VERSION": ""}
