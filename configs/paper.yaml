# The paper's full model (Table I, "Ours (Full)"): DSC encoder, PPO-Lagrangian and the
# 100 -> 200 -> 300 obstacle curriculum. Default of `python -m jaxnav.train`. Sized for one H100.
# With a curriculum the run length is the sum of the stages (total_env_steps is derived).
seed: 0
chunk_iterations: 50
env:
  num_obstacles: 300
  max_obstacles: 300
  max_speed: 4.0
network:
  dsc: true
ppo:
  num_envs: 8192
  unroll_length: 32
  num_minibatches: 8
  update_epochs: 4
  learning_rate: 0.0003
  entropy_coef: 0.01
  safe: true
  cost_limit: 0.02
  lambda_lr: 0.05
curriculum:
  - {num_obstacles: 100, env_steps: 100000000}
  - {num_obstacles: 200, env_steps: 100000000}
  - {num_obstacles: 300, env_steps: 100000000}
