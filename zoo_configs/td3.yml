# TD3 hyperparameters for the RL Zoo: `python train.py --algo td3 --env ENV`.

# rl-zoo3's own tuned Pendulum-v1 entry, unchanged.
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  gamma: 0.98
  buffer_size: 200000
  learning_starts: 10000
  noise_type: 'normal'
  noise_std: 0.1
  gradient_steps: 1
  train_freq: 1
  learning_rate: !!float 1e-3
  policy_kwargs: "dict(net_arch=[400, 300])"

# Baseline settings for the paper's tasks, the same for DDPG, TD3 and SAC: the same budget as QuadQ (4000 / 6000
# episodes), the task's discount gamma 0.95, SB3's usual off-policy settings otherwise (replay 200k, batch 256,
# 5000 warm-up steps, one gradient step per env step, [256, 256] networks), MultiInputPolicy on the Dict observation.
RampMerge-v1: &ramp_merge
  n_timesteps: 500000
  policy: 'MultiInputPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 200000
  learning_starts: 5000
  batch_size: 256
  gamma: 0.95
  train_freq: 1
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"

# RampMerge-v0 (the first version, kept to reproduce its results): the same settings, its own budget.
RampMerge-v0:
  <<: *ramp_merge
  n_timesteps: 400000

LaneChange-v0:
  n_timesteps: 800000
  policy: 'MultiInputPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 200000
  learning_starts: 5000
  batch_size: 256
  gamma: 0.95
  train_freq: 1
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"

# The joint tasks (both directions learned): the settings above, with gamma 0.99 as QuadQ's config of these
# tasks (zoo_configs/quadq_tuned.yml; at 0.95 not changing lanes has the better discounted return) and its
# budgets, so that every algorithm gets the same discount and the same number of steps.
LaneChangeJoint-v0:
  n_timesteps: 400000
  policy: 'MultiInputPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 200000
  learning_starts: 5000
  batch_size: 256
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"

RampMergeJoint-v0:
  n_timesteps: 600000
  policy: 'MultiInputPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 200000
  learning_starts: 5000
  batch_size: 256
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"
