"""jaxnav: safe, learned quadrotor navigation trained end to end in JAX (MJX + Flax)."""

import os as _os

# MuJoCo picks its OpenGL platform when it is first imported, which happens long before any
# rendering (jaxnav.env imports it). Without a display, default to EGL where an NVIDIA device
# and libEGL exist, else to OSMesa where it is installed; else leave MuJoCo's default (a
# platform whose library is missing makes `import mujoco` itself fail, as EGL did on a GPU
# machine without libEGL). A MUJOCO_GL set by the user wins.
if not _os.environ.get("DISPLAY") and "MUJOCO_GL" not in _os.environ:
    from ctypes.util import find_library as _find_library

    if _os.path.exists("/dev/nvidia0") and _find_library("EGL"):
        _os.environ["MUJOCO_GL"] = "egl"
    elif _find_library("OSMesa"):
        _os.environ["MUJOCO_GL"] = "osmesa"

__version__ = "0.1.0"
