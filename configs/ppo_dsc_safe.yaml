# Table I ablation row: PPO + DSC + Safe RL: PPO-Lagrangian, no curriculum.
total_env_steps: 300000000
seed: 0
chunk_iterations: 50
env:
  num_obstacles: 300   # one model per density: override with env.num_obstacles=100 / 200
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
