"""jaxnav: safe, learned quadrotor navigation trained end to end in JAX (MJX + Flax)."""

import os as _os

# MuJoCo picks its OpenGL platform when it is first imported, which happens long before any
# rendering (jaxnav.env imports it). Without a display, default to EGL where an NVIDIA device
# exists and to OSMesa otherwise; a MUJOCO_GL set by the user wins.
if not _os.environ.get("DISPLAY"):
    _os.environ.setdefault("MUJOCO_GL", "egl" if _os.path.exists("/dev/nvidia0") else "osmesa")

__version__ = "0.1.0"
