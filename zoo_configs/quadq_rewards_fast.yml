# QuadQ with reward weights from the Pareto front of the reward-tuning study (docs/results/tuning), the settings of
# zoo_configs/quadq_tuned.yml otherwise (its budget, 160k steps on the lane change). Compare entry quadq-rewards-fast.
#
# LaneChange-v0: trial 25 of study quadq-tuned-LaneChange-v0-rewards-v2 (40 trials of 50k steps, seed 0, the last
# checkpoint's 100 test scenarios). The front's next point faster than the paper's weights: completion time 3.2 s
# against 3.5 s, RMS jerk 1.22 m/s³ against 0.93, 100 % success (the points beyond it gain 0.5-0.6 s for +0.8 m/s³).
# The knee point of that front is the paper's Table 1 weights themselves (trial 0; the "quadq" entry with quadq_tuned.yml).
# RampMerge-v1: the study ran with QuadQ-fast; its knee point is zoo_configs/quadq_fast_rewards_knee.yml.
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
        lateral_deviation: 0.25522345860206935
        action: 3.0773956201214667
        yaw_rate: 0.3817718239619709
        time: 0.012450104093103723
