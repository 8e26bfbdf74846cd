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

# The paper's §5.2 configuration: Adam, replay memory 2000, batch 64, gamma 0.95, hard target update every 1000
# steps, lr 0.001 (ramp merge) / 0.0005 (lane change). Budget: 4000 / 6000 training episodes, converted to steps
# with the mean episode length of the scripted PD controller on the 100 evaluation scenarios (RampMerge-v1 127
# steps, RampMerge-v0 ~100, LaneChange-v0 ~130 at 10 Hz). Not given by the paper, ours: exploration noise 0.1,
# learning_starts 100, pretrain_steps 1000.
RampMerge-v1: &ramp_merge
  n_timesteps: 500000
  policy: 'QuadQPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 2000
  learning_starts: 100
  batch_size: 64
  gamma: 0.95
  tau: 1.0
  target_update_interval: 1000
  pretrain_steps: 1000
  exploration_noise_std: 0.1

# RampMerge-v0 (the first version, kept to reproduce its results): the same settings, its own budget.
RampMerge-v0:
  <<: *ramp_merge
  n_timesteps: 400000

LaneChange-v0:
  n_timesteps: 800000
  policy: 'QuadQPolicy'
  learning_rate: !!float 5e-4
  buffer_size: 2000
  learning_starts: 100
  batch_size: 64
  gamma: 0.95
  tau: 1.0
  target_update_interval: 1000
  pretrain_steps: 1000
  exploration_noise_std: 0.1

# The joint tasks (both directions learned): the paper's §5.2 settings of the task each one extends, for the record
# (gamma 0.95 fails the lane change, see quadq_tuned.yml); the budgets of quadq_tuned.yml (not trained).
LaneChangeJoint-v0:
  n_timesteps: 400000
  policy: 'QuadQPolicy'
  learning_rate: !!float 5e-4
  buffer_size: 2000
  learning_starts: 100
  batch_size: 64
  gamma: 0.95
  tau: 1.0
  target_update_interval: 1000
  pretrain_steps: 1000
  exploration_noise_std: 0.1

RampMergeJoint-v0:
  <<: *ramp_merge
  n_timesteps: 600000
