import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxnav.agents.distributions import Beta, from_action, to_action


@pytest.mark.parametrize("alpha, beta", [(1.2, 3.5), (2.0, 2.0), (7.5, 1.1)])
def test_log_prob_and_entropy_match_scipy(alpha, beta):
    d = Beta(jnp.full((3,), alpha), jnp.full((3,), beta))
    u = jnp.array([0.1, 0.5, 0.93])
    expected = stats.beta(alpha, beta).logpdf(np.asarray(u)).sum()
    assert float(d.log_prob(u)) == pytest.approx(expected, rel=1e-5)
    assert float(d.entropy()) == pytest.approx(3 * stats.beta(alpha, beta).entropy(), rel=1e-5)


def test_samples_follow_the_distribution():
    d = Beta(jnp.full((20000, 1), 2.0), jnp.full((20000, 1), 5.0))
    u = np.asarray(d.sample(jax.random.key(0)))[:, 0]
    assert u.min() > 0.0 and u.max() < 1.0
    assert stats.kstest(u, stats.beta(2.0, 5.0).cdf).pvalue > 1e-3


def test_mode_mean_and_action_mapping():
    d = Beta(jnp.array([3.0]), jnp.array([2.0]))
    assert float(d.mode()[0]) == pytest.approx(2.0 / 3.0)
    assert float(d.mean()[0]) == pytest.approx(0.6)
    np.testing.assert_allclose(to_action(jnp.array([0.0, 0.5, 1.0])), [-1.0, 0.0, 1.0])
    np.testing.assert_allclose(from_action(to_action(jnp.array([0.25]))), [0.25])
