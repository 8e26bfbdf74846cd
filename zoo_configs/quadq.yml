# QuadQ hyperparameters for the RL Zoo: `python train.py --algo quadq --env ENV`.
# Keys are QuadQ's constructor arguments plus the zoo's own (n_timesteps, n_envs, env_kwargs, policy_kwargs, ...).

# NAF-style QuadQ (MLP action network: Pendulum has no control-error observation).
# The same settings as tests/test_quadq_learning.py, which checks a mean return >= -400 after 20k steps.
Pendulum-v1:
  n_timesteps: 20000
  policy: 'QuadQPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 64
  gamma: 0.98
  tau: 0.005
  pretrain_steps: 0
  exploration_noise_std: 0.1
