# Reward weights of trial 0 of study 'quadq-tuned-LaneChange-v0-rewards-v2' (LaneChange-v0, quadq, 50000 steps per trial): collision_rate 0, rms_jerk 0.9312, completion_time 3.534, success_rate 1.
# python train.py --algo quadq --env LaneChange-v0 --conf-file /work/tune/LaneChange-v0-v2/config_trial_0.yml
LaneChange-v0:
  n_timesteps: 160000
  policy: QuadQPolicy
  learning_rate: lin_5e-4
  buffer_size: 100000
  learning_starts: 100
  batch_size: 64
  gamma: 0.99
  tau: 1.0
  target_update_interval: 1000
  pretrain_steps: 1000
  exploration_noise_std: 0.1
  env_kwargs:
    config:
      reward_weights:
        lateral_deviation: 0.05
        action: 0.5
        yaw_rate: 2.0
        time: 0.05
