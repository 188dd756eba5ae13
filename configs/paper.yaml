# The paper's full model (Table I, "Ours"): DSC encoder, PPO-Lagrangian, 300-obstacle forest.
# Default of `python -m jaxnav.train`. Sized for one H100.
total_env_steps: 300000000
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
  cost_limit: 0.05
  lambda_lr: 0.05
