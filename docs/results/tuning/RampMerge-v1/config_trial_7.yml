# Reward weights of trial 7 of study 'quadq-fast-RampMerge-v1-rewards' (RampMerge-v1, quadq, 50000 steps per trial): collision_rate 0, rms_jerk 2.152, completion_time 12.02, success_rate 0.94.
# python train.py --algo quadq --env RampMerge-v1 --conf-file /work/scratch/final/config_trial_7.yml
RampMerge-v1:
  n_timesteps: 500000
  policy: QuadQPolicy
  learning_rate: lin_1e-3
  buffer_size: 100000
  learning_starts: 100
  batch_size: 64
  gamma: 0.99
  tau: 0.005
  target_update_interval: 1
  pretrain_steps: 1000
  exploration_noise_std: 0.1
  n_steps: 10
  gradient_steps: 2
  policy_kwargs: 'dict(twin_value=True, pid_rate_mask=[1, 0], excluded_features={''observation'':
    [1], ''control_error_rate'': [1]})'
  exploration_noise_final_std: 0.02
  exploration_fraction: 0.5
  env_kwargs:
    config:
      reward_weights:
        gap_distance: 0.002357873072646738
        action: 0.24552259092329837
        time: 0.03108171348861197
