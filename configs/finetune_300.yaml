# Fine-tuning the shipped full model at 300 obstacles: init_from loads its params (network and
# observation must match), with a fresh Adam, its own linear learning-rate decay and lambda
# starting where the shipped run ended (0.15). No curriculum, so the actor head is kept.
# `python -m jaxnav.train --config configs/finetune_300.yaml [env.cost_ttc_weight=0.5 ...]`.
seed: 0
chunk_iterations: 50
total_env_steps: 78643200     # 300 iterations of 8,192 x 32
init_from: checkpoints/paper_full
env:
  num_obstacles: 300
  max_obstacles: 300
  max_speed: 4.0
network:
  dsc: true
  conv_impl: hybrid
  compute_dtype: bfloat16
ppo:
  num_envs: 8192
  unroll_length: 32
  num_minibatches: 8
  update_epochs: 4
  learning_rate: 0.0001
  entropy_coef: 0.01
  safe: true
  cost_limit: 0.03
  lambda_lr: 0.05
  lambda_init: 0.15
