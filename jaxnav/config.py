"""The run config: environment, network, PPO and curriculum settings composed in one file.

`load(path, overrides)` reads a YAML file (`configs/*.yaml`) and `key=value` overrides such as
`ppo.num_envs=1024 env.max_speed=6`; unknown keys and out-of-range values raise ConfigError
naming the field.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from jaxnav import configlib  # noqa: F401  (re-exported for the CLI)
from jaxnav.agents.networks import NetworkConfig
from jaxnav.agents.safe_ppo import PPOConfig
from jaxnav.configlib import ConfigError, param, validate
from jaxnav.env import EnvConfig

__all__ = ["ConfigError", "TrainConfig", "load", "to_dict", "from_dict"]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run."""

    total_env_steps: int = param(200_000_000, lo=1, doc="env steps over the whole run")
    seed: int = param(0, lo=0)
    chunk_iterations: int = param(20, lo=1, doc="iterations per compiled chunk between logs/checkpoints")
    keep_checkpoints: int = param(3, lo=1)
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def num_iterations(self) -> int:
        """Whole iterations that fit in total_env_steps (at least one)."""
        return max(1, self.total_env_steps // self.ppo.batch_size)


def load(path: str | Path | None = None, overrides: list[str] = ()) -> TrainConfig:
    return configlib.load(TrainConfig, path, overrides)


def to_dict(cfg: TrainConfig) -> dict:
    return configlib.to_dict(cfg)


def from_dict(data: dict) -> TrainConfig:
    return configlib.from_dict(TrainConfig, data)
