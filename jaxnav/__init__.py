"""jaxnav: safe, learned quadrotor navigation trained end to end in JAX (MJX + Flax)."""

__version__ = "0.1.0"
