# QuadQ with the sample-efficiency options on (issue 16): the config of `compare --algos quadq-fast` and of its
# ablations (quadq-fast-no-nstep, quadq-fast-no-twin, quadq-fast-1-gradient-step, quadq-fast-constant-noise), or
#   python train.py --algo quadq --env RampMerge-v1 --conf-file zoo_configs/quadq_fast.yml
#
# NOT MEASURED. These values are a starting point, not results: no run has been made with this file, and the study
# that would justify each choice (the quadq-fast entry against its four ablations and against quadq_tuned.yml and
# SAC, several seeds) has not run. Nothing here says that any of the options helps on these tasks.
#
# Each entry is the entry of zoo_configs/quadq_tuned.yml for the same env (its settings and budget, measured there),
# with four options added at values picked as plausible, not tuned:
# - n_steps: 3           3-step returns (0.3 s at 10 Hz), cut at episode ends and timeouts;
# - gradient_steps: 2    two updates per env step (pretrain_steps counts gradient steps: 1000 of them now end 500
#                        env steps after learning_starts);
# - policy_kwargs twin_value=True    two V heads, the TD target bootstrapping from their minimum;
# - exploration_noise_final_std: 0.02 with exploration_fraction: 0.5    the noise std decays linearly from the
#                        tuned 0.1 to 0.02 over the first half of the run, then stays there.
LaneChange-v0:
  n_timesteps: 160000
  policy: 'QuadQPolicy'
  learning_rate: lin_5e-4
  buffer_size: 100000
  learning_starts: 100
  batch_size: 64
  gamma: 0.99
  tau: 1.0
  target_update_interval: 1000
  pretrain_steps: 1000
  exploration_noise_std: 0.1
  n_steps: 3
  gradient_steps: 2
  policy_kwargs: "dict(twin_value=True)"
  exploration_noise_final_std: 0.02
  exploration_fraction: 0.5

RampMerge-v1:
  n_timesteps: 500000
  policy: 'QuadQPolicy'
  learning_rate: lin_1e-3
  buffer_size: 100000
  learning_starts: 100
  batch_size: 64
  gamma: 0.99
  tau: 1.0
  target_update_interval: 1000
  pretrain_steps: 1000
  exploration_noise_std: 0.1
  n_steps: 3
  gradient_steps: 2
  policy_kwargs: "dict(twin_value=True)"
  exploration_noise_final_std: 0.02
  exploration_fraction: 0.5
