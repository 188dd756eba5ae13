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
from jaxnav.curriculum import Stage, stage_iterations
from jaxnav.env import EnvConfig

__all__ = ["ConfigError", "TrainConfig", "load", "to_dict", "from_dict"]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run."""

    total_env_steps: int = param(200_000_000, lo=1, doc="env steps over the whole run (set by a curriculum)")
    seed: int = param(0, lo=0)
    chunk_iterations: int = param(20, lo=1, doc="iterations per compiled chunk between logs/checkpoints")
    keep_checkpoints: int = param(3, lo=1)
    # A save blocks the loop about 0.6 s on an H100 (benchmarks/RESULTS.md), 5% of a 13 s chunk.
    # The last chunk of a call and of every stage always saves; a crash loses at most this many
    # chunks minus one.
    checkpoint_every: int = param(1, lo=1, doc="chunks between checkpoints")
    # Fine-tuning: start from the params of this run dir, export or checkpoint folder (same
    # network and observation), with a fresh optimiser, this run's schedule and lambda_init.
    init_from: str = param("", doc="params to start from (path); empty: random init")
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    # Density stages, e.g. [{num_obstacles: 100, env_steps: 1e8}, ...]; empty: one stage at
    # env.num_obstacles. With stages, total_env_steps becomes their (chunk-rounded) sum.
    curriculum: tuple[Stage, ...] = ()

    def __post_init__(self) -> None:
        validate(self)
        if self.curriculum:
            worst = max(s.num_obstacles for s in self.curriculum)
            if worst > self.env.max_obstacles:
                raise ConfigError(
                    f"TrainConfig.curriculum asks for {worst} obstacles: must be at most env.max_obstacles="
                    f"{self.env.max_obstacles}"
                )
            total = sum(self.stage_iterations) * self.ppo.batch_size
            object.__setattr__(self, "total_env_steps", total)

    @property
    def stage_iterations(self) -> list[int]:
        """Iterations of each curriculum stage (whole chunks); [num_iterations] without one."""
        if not self.curriculum:
            return [self.num_iterations]
        return stage_iterations(self.curriculum, self.ppo.batch_size, self.chunk_iterations)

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
