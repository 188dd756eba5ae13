# The last phase of the shipped model (checkpoints/paper_full/README.md): the curriculum model
# (configs/paper.yaml, 433M env steps) fine-tuned at 300 obstacles with the collision and
# abnormal penalties raised from 50 / 20 to 150. init_from loads its params (network and
# observation must match) with a fresh Adam, this run's own linear learning-rate decay and
# lambda starting where the curriculum ended (0.15). No curriculum here, so the actor head is
# kept. 600 iterations, 157M env steps, 87 s on one H100 (session 82; 3.4 min when shipped).
#   python -m jaxnav.train --config configs/finetune_300.yaml
# The control (the paper's penalties, 300 iterations) and the closing-speed cost variant:
#   ... env.collision_penalty=50 env.abnormal_penalty=20 total_env_steps=78643200
#   ... env.collision_penalty=50 env.abnormal_penalty=20 total_env_steps=78643200 env.cost_ttc_weight=0.5
seed: 0
chunk_iterations: 10          # as in paper.yaml, so that both phases run one compiled chunk
total_env_steps: 157286400    # 600 iterations of 16,384 x 16 (the shipped run: 8,192 x 32)
init_from: checkpoints/paper_full_learner
env:
  num_obstacles: 300
  max_obstacles: 300
  max_speed: 4.0
  collision_penalty: 150.0    # the paper's -50: at gamma 0.99 (2 s horizon) speed outweighs it
  abnormal_penalty: 150.0     # raised with it, so that a climb is no cheaper escape than a crash
network:
  dsc: true
  conv_impl: bmm_cm          # as in paper.yaml; init_from's base may hold another lowering
  compute_dtype: bfloat16
ppo:
  num_envs: 16384             # as in paper.yaml (session 82); the shipped run used 8,192 x 32
  unroll_length: 16
  num_minibatches: 8
  update_epochs: 4
  learning_rate: 0.0001
  entropy_coef: 0.01
  safe: true
  cost_limit: 0.03
  lambda_lr: 0.05
  lambda_init: 0.15
  flat_optimizer: true        # as in paper.yaml: the same steps, 1.13x the env steps/s (one H200)
  beta_sampler: loopless      # as in paper.yaml: the same distribution, 1.11x (one H100)
