"""benchmarks/profile_kernels.py: kernels traced, read back and charged to their source lines."""

import tempfile

import jax
import jax.numpy as jnp

from benchmarks.profile_kernels import (
    busy_ns,
    bytes_by_part,
    copy_bandwidth,
    executions,
    hlo_bytes,
    hlo_sources,
    kernel_events,
    part,
    scope,
    shape_bytes,
)


def _work(x):
    y = jnp.sin(x) @ x.T  # the matmul line
    return jnp.tanh(y).sum()


def test_traced_kernels_are_charged_to_the_lines_that_made_them():
    x = jnp.ones((256, 256))
    compiled = jax.jit(_work).lower(x).compile()
    sources = hlo_sources(compiled.as_text())
    here = f"test_profile_kernels.py:{_work.__code__.co_firstlineno + 1}"
    assert here in {where for _, where, _ in sources.values()}
    assert any(path.endswith("tests/test_profile_kernels.py") for _, _, path in sources.values())
    jax.block_until_ready(compiled(x))
    trace_dir = tempfile.mkdtemp()
    jax.profiler.start_trace(trace_dir)
    jax.block_until_ready(compiled(x))
    jax.profiler.stop_trace()
    events, lines = kernel_events(trace_dir)
    assert events and lines
    # Some kernel of the call was an instruction of this module, from the matmul's line.
    assert any(sources.get(op, ("", ""))[1] == here for op, _, _ in events)
    assert all(d >= 0 for _, _, d in events)


def test_busy_time_counts_overlapping_kernels_once():
    events = [("a", 0.0, 10.0), ("b", 5.0, 10.0), ("c", 30.0, 5.0), ("d", 31.0, 1.0)]
    assert busy_ns(events) == 15.0 + 5.0


def test_scope_drops_loop_plumbing_and_the_primitive():
    name = "jit(<lambda>)/while/body/closed_call/transpose(jvp(ActorCritic))/encoder/conv2/dot_general"
    assert scope(name) == "transpose(jvp(ActorCritic))/encoder/conv2"


def test_kernels_are_sorted_into_the_parts_of_an_iteration():
    loop = "jit(<lambda>)/while/body/eval_jaxpr"
    enc = f"{loop}/jvp(ActorCritic)/encoder/encoder._convs/conv2/dot_general"
    assert part("/x/jaxnav/agents/networks.py", enc) == "update: network forward + backward"
    bwd = f"{loop}/transpose(jvp(ActorCritic))/trunk0/transpose"
    assert part("/site/flax/linen/linear.py", bwd) == "update: network forward + backward"
    assert part("/x/jaxnav/agents/networks.py", f"{loop}/ActorCritic/encoder/conv1/add") == "rollout: network forward"
    assert part("/site/mujoco/mjx/_src/smooth.py", f"{loop}/step/euler/cholesky") == "env: MJX physics"
    assert part("/x/jaxnav/sim/lidar.py", f"{loop}/vmap()/lt") == "env: LiDAR"
    assert part("/x/jaxnav/sim/math.py", f"{loop}/vmap()/mul") == "env: step, reset, controller, forest"
    assert part("/x/jaxnav/vec_env.py", f"{loop}/cond/scatter") == "env: step, reset, controller, forest"
    assert part("/x/jaxnav/agents/distributions.py", f"{loop}/jit(_beta)/add") == "Beta sampling and log-densities"
    assert part("/site/optax/_src/update.py", f"{loop}/add") == "optimizer (optax)"
    ppo = part("/x/jaxnav/agents/safe_ppo.py", f"{loop}/jit(_shuffle)/gather")
    assert ppo == "PPO bookkeeping (GAE, shuffles, losses)"
    assert part("/site/jax/_src/random.py", f"{loop}/threefry") == "other library code"
    assert part("?", "?") == "no source line"


def test_the_encoders_activations_are_charged_to_their_layers():
    """Each conv layer's ELU runs under `<layer>_act`, forward and backward, so that a kernel
    profile can tell whose activation a kernel is (the activations run outside the layer modules)."""
    from jaxnav.agents.networks import NetworkConfig, make_network

    net, init = make_network(NetworkConfig(conv_impl="bmm_cm", compute_dtype="bfloat16"))
    params, obs = init(jax.random.key(0)), jnp.ones((8, 157))

    def loss(p):
        dist, v, c = net.apply({"params": p}, obs)
        return dist.alpha.sum() + v.sum() + c.sum()

    op_names = [op for op, _, _ in hlo_sources(jax.jit(jax.grad(loss)).lower(params).compile().as_text()).values()]
    for layer in ("conv1", "conv2", "dsc3", "dsc4"):
        forward = [op for op in op_names if f"/{layer}_act/" in op and "transpose(" not in op]
        backward = [op for op in op_names if f"/{layer}_act/" in op and "transpose(" in op]
        assert forward and backward, (layer, forward[:2], backward[:2])


def test_shape_bytes_of_arrays_tuples_and_scalars():
    assert shape_bytes("bf16[32768,64]{1,0}") == 32768 * 64 * 2
    assert shape_bytes("(f32[2]{0}, pred[3]{0})") == 2 * 4 + 3
    assert shape_bytes("f32[]") == 4


def test_hlo_bytes_counts_operands_and_result_and_not_a_gemms_workspace():
    text = """
  %p0 = bf16[128,64]{1,0} parameter(0)
  %p1 = bf16[64,32]{1,0} parameter(1)
  %gemm.1 = (bf16[128,32]{1,0}, s8[33554432]{0}) custom-call(%p0, %p1), custom_call_target="__cublas$gemm"
  ROOT %add_fusion.2 = f32[128,32]{1,0} fusion(%gemm.1, %p1), kind=kLoop, calls=%fused_computation
"""
    b = hlo_bytes(text)
    assert b["gemm.1"] == (128 * 64 + 64 * 32 + 128 * 32) * 2
    # A fusion reading the gemm's tuple is charged the whole tuple: the bytes are an upper bound.
    assert b["add_fusion.2"] == 128 * 32 * 4 + (128 * 32 * 2 + 33554432) + 64 * 32 * 2


def test_the_traced_kernel_of_an_elementwise_pass_is_charged_its_bytes():
    x = jnp.ones((512, 512))
    compiled = jax.jit(lambda a: jnp.sin(a) * 2).lower(x).compile()
    nbytes = hlo_bytes(compiled.as_text())
    jax.block_until_ready(compiled(x))
    trace_dir = tempfile.mkdtemp()
    jax.profiler.start_trace(trace_dir)
    jax.block_until_ready(compiled(x))
    jax.profiler.stop_trace()
    events, _ = kernel_events(trace_dir)
    charged = {nbytes[op] for op, _, _ in events if op in nbytes}
    assert 2 * x.nbytes in charged, (charged, [op for op, _, _ in events])
    assert copy_bandwidth(4, reps=2) > 0


def test_bytes_are_summed_by_part_with_each_parts_mean_rate():
    # The first instruction launches two kernels a run (a gemm and its split-K pass): 8 kernels,
    # 4 runs, so its bytes count 4 times.
    rows = [
        dict(part="update", ms=2.0, calls=8.0, runs=4.0, mb_per_call=500.0, excess_ms=-1.0),
        dict(part="update", ms=1.0, calls=1.0, runs=1.0, mb_per_call=1000.0, excess_ms=0.5),
        dict(part="env", ms=4.0, calls=2.0, runs=2.0, mb_per_call=100.0, excess_ms=3.0),
    ]
    env, update = bytes_by_part(rows)
    assert env == dict(part="env", ms=4.0, gb=0.2, gb_per_s=50.0, unexplained_ms=3.0)
    # 2 + 1 GB in 3 ms; a kernel faster than the probe's rate adds nothing to the unexplained ms.
    assert update == dict(part="update", ms=3.0, gb=3.0, gb_per_s=1000.0, unexplained_ms=0.5)


def test_an_ops_unbroken_run_of_kernels_is_one_execution():
    # "gemm" launches two kernels each time it runs (in either order of the event list).
    events = [("gemm", 0, 1), ("add", 5, 1), ("gemm", 1, 1), ("gemm", 6, 1), ("gemm", 7, 1), ("add", 9, 1)]
    assert executions(events) == {"gemm": 2, "add": 2}
