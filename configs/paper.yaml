# The paper's full model (Table I, "Ours (Full)"): DSC encoder, PPO-Lagrangian and the
# 100 -> 200 -> 300 obstacle curriculum. Default of `python -m jaxnav.train`. Sized for one H100.
# With a curriculum the run length is the sum of the stages (total_env_steps is derived).
# These are the settings of the shipped model (checkpoints/paper_full/README.md), trained (in
# two GPU calls: a 7.4-minute run and a warm resume) with Adam per parameter leaf
# (`ppo.flat_optimizer`, set since, takes the same steps in fewer kernels), `jax.random.beta`
# actions (`ppo.beta_sampler`, set since, draws the same distribution with other random numbers)
# and 50-iteration chunks, at 8,192 envs x 32 steps (`ppo.num_envs`, set since: same batch).
# Stages are rounded to whole chunks: with 10-iteration chunks they train 230 / 230 / 1,140
# iterations (419M env steps, the plan below to 0.2%). The shipped checkpoints were trained with
# `chunk_iterations=50` (250 / 250 / 1,150 iterations, 433M): pass that to reproduce them.
seed: 0
chunk_iterations: 10
env:
  num_obstacles: 300
  max_obstacles: 300
  max_speed: 4.0
network:
  dsc: true
  # 1.21x the env steps/s of `hybrid` on one H200, same params and function (RESULTS.md, session
  # 63); the shipped checkpoints were trained with `hybrid`, which fine-tunes as this.
  conv_impl: bmm_cm
  compute_dtype: bfloat16   # encoder matmuls only; parameters, trunk and heads stay float32
ppo:
  # The same 262,144-sample batch as the shipped model's 8,192 x 32, split over twice the envs:
  # 1.085x the env steps/s on one H100 (half the sequential env steps, each over twice the
  # envs), and the recipe met every target in two seeds (RESULTS.md, session 82). Pass
  # `ppo.num_envs=8192 ppo.unroll_length=32` to reproduce the shipped checkpoints.
  num_envs: 16384
  unroll_length: 16
  num_minibatches: 8
  update_epochs: 4
  learning_rate: 0.0003
  entropy_coef: 0.01
  safe: true
  cost_limit: 0.03          # 0.02 bound from 200 obstacles on and cost success at 300; 0.05 never bound
  lambda_lr: 0.05
  flat_optimizer: true      # 1.13x the env steps/s of per-leaf Adam on one H200, same steps (RESULTS.md)
  # 1.11x the env steps/s of jax.random.beta on one H100 (RESULTS.md, session 65): the same
  # Beta distribution without data-dependent loops; other draws than the shipped checkpoints saw.
  beta_sampler: loopless
curriculum:
  - {num_obstacles: 100, env_steps: 60000000}
  - {num_obstacles: 200, env_steps: 60000000}
  - {num_obstacles: 300, env_steps: 300000000}
