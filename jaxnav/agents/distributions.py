"""The Beta policy over [0, 1]^d, mapped affinely to actions in [-1, 1]^d.

Log-probabilities and entropies are those of the Beta variable u (the affine map a = 2u - 1
shifts every log-density by the same constant, which cancels in PPO's ratio).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from jax.scipy.special import betaln, digamma
from jax.scipy.stats import beta as beta_dist

# Samples are kept this far inside (0, 1): float32 Beta draws can round to the bounds, where
# the log-density is infinite.
EPS = 1e-6
# Marsaglia-Tsang proposals per Gamma draw of the loopless sampler. For a shape >= 1 (boosted
# below 1) one proposal is rejected with probability under 0.049 (worst at shape 1), so all 8
# are with probability under 3.3e-11.
PROPOSALS = 8
SAMPLERS = ("jax", "loopless")


def loopless_log_gamma(key: jax.Array, a: jax.Array, proposals: int = PROPOSALS) -> jax.Array:
    """log of a Gamma(a, 1) draw per element of a (a > 0), without data-dependent loops.

    The same method as `jax.random.loggamma` (Marsaglia and Tsang 2000, with the boost
    Gamma(a) = Gamma(a + 1) U^(1/a) for a < 1, in log space), but `proposals` proposals are
    drawn at once and the first accepted one is kept: the first acceptance of i.i.d. proposals
    is distributed as the target. jax's sampler loops until every element of the batch has
    accepted; on a GPU each loop step's condition is copied to the host, a sync that stalls the
    device. Where no proposal is accepted (under 3.3e-11 per draw with 8) the last one is kept,
    which is not exact: the only bias, of that order.
    """
    k_x, k_u, k_boost = jax.random.split(key, 3)
    boost = a < 1.0
    d = jnp.where(boost, a + 1.0, a) - 1.0 / 3.0
    c = jax.lax.rsqrt(9.0 * d)
    x = jax.random.normal(k_x, (proposals, *a.shape), a.dtype)
    u = jax.random.uniform(k_u, (proposals, *a.shape), a.dtype)
    v = (1.0 + c * x) ** 3
    log_v = jnp.log(jnp.maximum(v, jnp.finfo(a.dtype).tiny))  # finite where v <= 0 (rejected)
    accept = (v > 0.0) & (jnp.log(u) < 0.5 * x * x + d - d * v + d * log_v)
    first = jnp.argmax(accept.at[-1].set(True), axis=0)  # the last proposal when none accepted
    log_g = jnp.log(d) + jnp.take_along_axis(log_v, first[None], axis=0)[0]
    # log U / a, with log U = -Exponential (log1p(-U) of a uniform in [0, 1) is finite).
    log_boost = jnp.log1p(-jax.random.uniform(k_boost, a.shape, a.dtype)) / a
    return jnp.where(boost, log_g + log_boost, log_g)


def beta_sample(key: jax.Array, alpha: jax.Array, beta: jax.Array, sampler: str = "jax") -> jax.Array:
    """A Beta(alpha, beta) draw per element: `jax.random.beta` ("jax") or Ga / (Ga + Gb) of two
    `loopless_log_gamma` draws ("loopless"; sigmoid(log Ga - log Gb) is that ratio)."""
    if sampler == "jax":
        return jax.random.beta(key, alpha, beta)
    if sampler != "loopless":
        raise ValueError(f"sampler={sampler!r}: expected one of {SAMPLERS}")
    k_a, k_b = jax.random.split(key)
    shape = jnp.broadcast_shapes(jnp.shape(alpha), jnp.shape(beta))
    alpha, beta = jnp.broadcast_to(alpha, shape), jnp.broadcast_to(beta, shape)
    return jax.nn.sigmoid(loopless_log_gamma(k_a, alpha) - loopless_log_gamma(k_b, beta))


@struct.dataclass
class Beta:
    """Independent Beta(alpha, beta) per action dimension; alpha, beta: [..., d]."""

    alpha: jax.Array
    beta: jax.Array

    def sample(self, key: jax.Array, sampler: str = "jax") -> jax.Array:
        """u in (0, 1), shape of alpha (`beta_sample`'s `sampler`)."""
        u = beta_sample(key, self.alpha, self.beta, sampler)
        return jnp.clip(u, EPS, 1.0 - EPS)

    def log_prob(self, u: jax.Array) -> jax.Array:
        """Sum over the last axis of log Beta(u; alpha, beta)."""
        return jnp.sum(beta_dist.logpdf(u, self.alpha, self.beta), axis=-1)

    def entropy(self) -> jax.Array:
        """Sum over the last axis of the differential entropy."""
        a, b = self.alpha, self.beta
        h = betaln(a, b) - (a - 1) * digamma(a) - (b - 1) * digamma(b) + (a + b - 2) * digamma(a + b)
        return jnp.sum(h, axis=-1)

    def mode(self) -> jax.Array:
        """The density's peak (alpha, beta > 1 by construction of the actor head)."""
        return (self.alpha - 1.0) / (self.alpha + self.beta - 2.0)

    def mean(self) -> jax.Array:
        return self.alpha / (self.alpha + self.beta)


def to_action(u: jax.Array) -> jax.Array:
    """[0, 1] -> [-1, 1]: a = a_min + u (a_max - a_min) with a in [-1, 1]."""
    return 2.0 * u - 1.0


def from_action(a: jax.Array) -> jax.Array:
    return jnp.clip((a + 1.0) / 2.0, EPS, 1.0 - EPS)
