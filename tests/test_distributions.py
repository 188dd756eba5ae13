import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxnav.agents.distributions import Beta, beta_sample, from_action, loopless_log_gamma, to_action


@pytest.mark.parametrize("alpha, beta", [(1.2, 3.5), (2.0, 2.0), (7.5, 1.1)])
def test_log_prob_and_entropy_match_scipy(alpha, beta):
    d = Beta(jnp.full((3,), alpha), jnp.full((3,), beta))
    u = jnp.array([0.1, 0.5, 0.93])
    expected = stats.beta(alpha, beta).logpdf(np.asarray(u)).sum()
    assert float(d.log_prob(u)) == pytest.approx(expected, rel=1e-5)
    assert float(d.entropy()) == pytest.approx(3 * stats.beta(alpha, beta).entropy(), rel=1e-5)


@pytest.mark.parametrize("sampler", ["jax", "loopless"])
@pytest.mark.parametrize("alpha, beta", [(2.0, 5.0), (1.2, 3.5), (3.0, 3.0), (7.5, 1.1), (0.5, 0.8)])
def test_samples_follow_the_distribution(sampler, alpha, beta):
    d = Beta(jnp.full((50000, 1), alpha), jnp.full((50000, 1), beta))
    u = np.asarray(d.sample(jax.random.key(0), sampler))[:, 0]
    assert u.min() > 0.0 and u.max() < 1.0
    assert stats.kstest(u, stats.beta(alpha, beta).cdf).pvalue > 1e-3


def test_mode_mean_and_action_mapping():
    d = Beta(jnp.array([3.0]), jnp.array([2.0]))
    assert float(d.mode()[0]) == pytest.approx(2.0 / 3.0)
    assert float(d.mean()[0]) == pytest.approx(0.6)
    np.testing.assert_allclose(to_action(jnp.array([0.0, 0.5, 1.0])), [-1.0, 0.0, 1.0])
    np.testing.assert_allclose(from_action(to_action(jnp.array([0.25]))), [0.25])


def dynamic_loops(compiled_hlo: str) -> int:
    """While loops whose trip count XLA could not fix at compile time (data-dependent ones)."""
    loops = [line for line in compiled_hlo.splitlines() if re.search(r"= .*\bwhile\(", line)]
    return sum("known_trip_count" not in line for line in loops)


@pytest.mark.parametrize("a", [0.3, 1.0, 2.5, 40.0])
def test_loopless_gamma_follows_the_distribution(a):
    g = np.exp(np.asarray(loopless_log_gamma(jax.random.key(0), jnp.full((50000,), a))))
    assert stats.kstest(g, stats.gamma(a).cdf).pvalue > 1e-3


def test_loopless_sampler_compiles_without_data_dependent_loops():
    """jax.random.beta loops until every element has accepted (a host sync per step on a GPU);
    the loopless sampler's only loops are threefry's fixed rounds."""
    a = jnp.full((64, 3), 2.0)
    hlo = {
        s: jax.jit(lambda k, a, s=s: beta_sample(k, a, a, s)).lower(jax.random.key(0), a).compile().as_text()
        for s in ("jax", "loopless")
    }
    assert dynamic_loops(hlo["jax"]) > 0
    assert dynamic_loops(hlo["loopless"]) == 0
    with pytest.raises(ValueError, match="sampler='gibbs'"):
        beta_sample(jax.random.key(0), a, a, "gibbs")


def test_the_rollout_samples_with_the_configured_sampler():
    """With ppo.beta_sampler=loopless the compiled rollout keeps no data-dependent loop; with
    jax's sampler it keeps four (its two Gamma draws' rejection loops, each with an inner one)."""
    from jaxnav import config as C
    from jaxnav.train import build_program

    tiny = ["ppo.num_envs=4", "ppo.unroll_length=2", "ppo.num_minibatches=1", "ppo.beta_sampler=loopless"]
    prog = build_program(C.load("configs/smoke.yaml", tiny))
    state = jax.jit(prog.init)(jax.random.key(0))
    args = (state.params, state.env_state, state.episode, jax.random.key(1))
    assert dynamic_loops(jax.jit(prog.rollout).lower(*args).compile().as_text()) == 0
