# A tiny run that finishes on a 2-core CPU in about 3-6 minutes (the machine's speed varies) and
# learns to reach the goal (8+ m away, 20 obstacles): about 0.8 deterministic success on 32
# fixed-seed episodes. On the 2026-12-20 AMD EPYC CI machine: 2 min 56 s end to end (compile
# 52 s), then `python -m jaxnav.evaluate --obstacles 20 --episodes 32` gave 0.81 success.
# Small network, sparse forest, few envs: for trying the pipeline, not for results.
total_env_steps: 327680
seed: 0
chunk_iterations: 10
env:
  num_obstacles: 20
  max_obstacles: 32
  max_episode_seconds: 20.0
  policy_substeps: 8  # 25 Hz: twice the time per decision, so the short run learns
  vel_weight: 0.5     # the default 0.25 is per 50 Hz step: same weight per second
  forest:
    min_start_goal_distance: 8.0
  lidar:
    cull_k: 16
network:
  conv_channels: [8, 16, 32, 32]
  embed_dim: 32
  state_dim: 16
  trunk: [64]
ppo:
  num_envs: 128
  unroll_length: 16
  num_minibatches: 4
  update_epochs: 4
  learning_rate: 0.001
  safe: true
  cost_limit: 0.05  # what the smoke run was tuned with; 20 sparse obstacles cost little anyway
