import os
import tempfile

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
os.environ.setdefault("MUJOCO_GL", "osmesa")
# The CPU suite is compile-bound: XLA's backend optimisations cost more than they save on tiny
# programs (about 30% of the compile-bound tests' time). Set in the environment, before jax
# loads, so notebook kernels compile alike and share the cache. Tests that train for real take
# the `optimized_xla` fixture.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import jax  # noqa: E402
import pytest  # noqa: E402

# Also set in-process, in case something imported jax before this file did.
jax.config.update("jax_disable_most_optimizations", os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] == "1")

# Many tests build the same small programs: a persistent compilation cache shared by the
# session compiles each once (the CPU suite is compile-bound).
os.environ.setdefault("JAXNAV_TEST_CACHE", tempfile.mkdtemp(prefix="jaxcc-"))  # notebook kernels share it
jax.config.update("jax_compilation_cache_dir", os.environ["JAXNAV_TEST_CACHE"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_collection_modifyitems(config, items):
    """Notebooks last: their kernels then find the training and evaluation programs the tests
    compiled (same tiny configs) in the shared compilation cache."""
    items.sort(key=lambda item: item.nodeid.startswith("tests/test_notebooks.py"))


@pytest.fixture
def optimized_xla():
    """Full XLA optimisation for a test whose run time, not compile time, dominates (a real
    training run). The flag is read when XLA compiles, not part of jit's in-memory cache key: a
    function jitted and compiled before the test keeps its unoptimised executable. `train()`
    and `rollout_episodes` jit afresh on each call, so the smoke run compiles optimised."""
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    yield
    jax.config.update("jax_disable_most_optimizations", before)


@pytest.fixture
def open_manager():
    """`checkpoint.manager` for a test: every manager it opens is closed at teardown (closing
    waits for orbax's saves and ends its threads), however the test ends."""
    from jaxnav import checkpoint

    opened = []

    def open_(run_dir, *args, **kwargs):
        opened.append(checkpoint.manager(run_dir, *args, **kwargs))
        return opened[-1]

    yield open_
    for mgr in opened:
        mgr.close()
