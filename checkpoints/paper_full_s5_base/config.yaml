total_env_steps: 432537600
seed: 5
chunk_iterations: 50
keep_checkpoints: 3
checkpoint_every: 5
init_from: ''
env:
  num_obstacles: 300
  max_obstacles: 300
  max_speed: 4.0
  max_vertical_speed: 1.0
  policy_substeps: 4
  max_episode_seconds: 30.0
  goal_radius: 0.5
  height_band:
  - 1.0
  - 2.0
  ground_altitude: 0.2
  max_altitude: 3.0
  max_tilt_deg: 70.0
  vel_weight: 0.25
  safety_weight: 1.0
  height_weight: 1.0
  smooth_weight: 1.0
  safety_eps: 0.1
  success_reward: 100.0
  collision_penalty: 50.0
  abnormal_penalty: 20.0
  safe_distance: 1.0
  cost_margin_weight: 0.5
  cost_ttc_weight: 0.0
  ttc_horizon: 1.0
  forest:
    num_obstacles: 300
    max_obstacles: 300
    arena_half_size: 20.0
    diameter_range:
    - 0.4
    - 1.0
    height_bands:
    - - 1.0
      - 2.0
    - - 2.0
      - 4.0
    - - 4.0
      - 5.0
    clearance: 1.0
    spawn_margin: 2.0
    min_start_goal_distance: 20.0
    altitude: 1.5
  lidar:
    num_azimuth: 36
    elevations_deg:
    - -30.0
    - -10.0
    - 0.0
    - 10.0
    range: 4.0
    cull_k: 32
  quadrotor:
    mass: 0.716
    inertia:
    - 0.007
    - 0.007
    - 0.012
    arm_length: 0.17
    thrust_coefficient: 8.54858e-06
    moment_coefficient: 1.36777e-07
    max_rotor_speed: 838.0
    rotor_time_constant: 0.02
    collision_radius: 0.2
    timestep: 0.005
  controller:
    velocity_gain:
    - 3.0
    - 3.0
    - 4.0
    attitude_frequency:
    - 22.0
    - 22.0
    - 6.0
    attitude_damping: 0.9
    max_tilt_deg: 35.0
    max_climb_accel: 6.0
    max_sink_accel: 4.0
network:
  dsc: true
  conv_channels:
  - 16
  - 64
  - 128
  - 128
  embed_dim: 128
  state_dim: 64
  trunk:
  - 192
  - 64
  beta_offset: 1.0
  beta_init: 3.0
  compute_dtype: bfloat16
  activation: elu
  conv_impl: hybrid
  encoder: conv
  mlp_hidden: 336
  bias_grad: autodiff
  layout: nhwc
ppo:
  num_envs: 8192
  unroll_length: 32
  num_minibatches: 8
  update_epochs: 4
  learning_rate: 0.0003
  anneal_lr: true
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.2
  value_coef: 0.5
  cost_value_coef: 0.5
  entropy_coef: 0.01
  max_grad_norm: 0.5
  flat_optimizer: true
  reward_scale: 0.1
  normalize_advantage: true
  safe: true
  lambda_init: 0.0
  lambda_lr: 0.05
  cost_limit: 0.03
curriculum:
- num_obstacles: 100
  env_steps: 60000000
- num_obstacles: 200
  env_steps: 60000000
- num_obstacles: 300
  env_steps: 300000000
