# QuadQ-fast (zoo_configs/quadq_fast.yml, its budget: 500k steps) with the reward weights of the front's fastest point
# in the RampMerge-v1 reward-tuning study (docs/results/tuning): trial 30 of study quadq-fast-RampMerge-v1-rewards (40
# distinct weight sets of 50k steps, seed 0, the last checkpoint's 100 test scenarios): 98 % success, the study's best,
# no collision, RMS jerk 3.12 m/s³ and completion time 10.7 s, against 88 %, 1.87 m/s³ and 14.1 s for the paper's
# Table 1 weights (trial 0). Against the paper's weights its slot-tracking weight w_s1 is 5x, its action weight 0.7x.
# Exported with `tune_rewards ... --n-trials 0 --export 30`. Compare entry quadq-fast-rewards-fast, beside quadq-fast:
#   python -m sb3_quadq.experiments.compare --algos quadq-fast quadq-fast-rewards-fast --envs RampMerge-v1 --seeds 0 1 2 --out OUT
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
        gap_distance: 0.05275917145448545
        action: 0.344634724056885
        time: 0.06117702002758769
