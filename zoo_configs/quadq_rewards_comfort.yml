# QuadQ with reward weights from the Pareto front of the reward-tuning study (docs/results/tuning), the settings of
# zoo_configs/quadq_tuned.yml otherwise (its budget, 160k steps on the lane change). Compare entry quadq-rewards-comfort.
#
# LaneChange-v0: trial 32 of study quadq-tuned-LaneChange-v0-rewards-v2 (40 trials of 50k steps, seed 0, the last
# checkpoint's 100 test scenarios). The front's smoothest point with ≥ 95 % success: RMS jerk 0.73 m/s³ against the
# paper weights' 0.93, completion time 4.9 s against 3.5 s, 98 % success against 100 %.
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
        lateral_deviation: 0.03723572452041535
        action: 0.6551634500732213
        yaw_rate: 1.0015729012516392
        time: 0.012450104093103723
