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


@struct.dataclass
class Beta:
    """Independent Beta(alpha, beta) per action dimension; alpha, beta: [..., d]."""

    alpha: jax.Array
    beta: jax.Array

    def sample(self, key: jax.Array) -> jax.Array:
        """u in (0, 1), shape of alpha."""
        u = jax.random.beta(key, self.alpha, self.beta)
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
