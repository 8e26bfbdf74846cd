# Tuned QuadQ variants (use with --conf-file zoo_configs/quadq_tuned.yml).
#
# QuadQ on LaneChange-v0 with three changes from the paper's §5.2 configuration (the `LaneChange-v0` entry of
# zoo_configs/quadq.yml, kept unchanged for reproducing the paper). Use it with
#   python train.py --algo quadq --env LaneChange-v0 --conf-file zoo_configs/quadq_tuned.yml
#
# - gamma 0.99 instead of 0.95. With the Table 1 reward, at gamma 0.95 (horizon about 2 s, where a lane change
#   takes 4-5 s) NOT changing lanes has the better discounted return from the command on: -4.4 against -5.7 for
#   the scripted PD. The two are equal at about gamma 0.965; at 0.99 they are -15.5 and -8.0
#   (docs/environments.md, "Discounting"). With the paper config, QuadQ learns to leave the lane change out.
# - buffer_size 100000 instead of 2000. At gamma 0.99 with the paper's 2000 transitions (about 13 episodes)
#   QuadQ still ended in 0 % success at 12.5k-87.5k steps (seed 0): mu learned to damp all lateral motion
#   (T_trs of the lateral channel 3-5 s). With 100000 transitions it reached 87 % at 50k steps (30 test
#   episodes).
# - learning_rate lin_5e-4 (the paper's 5e-4, decayed linearly to 0 over the run) instead of a constant 5e-4. With a
#   constant rate the runs oscillate late: before the mu saturation guard, seed 0 fell from 100 % success (120k
#   steps) to 73 % (147k) and back to 99 % (160k); with the guard it peaked at 100 % (93k-120k) and drifted to 97 %,
#   97 %, 94 % at 133k-160k (the failures: timeouts, the change not settled in time).
# Everything else is the paper's. The budget is 160k steps (the README's results table has what it reaches); the
# paper's 800k are not checked with this config.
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

# QuadQ on RampMerge-v1 with the same two changes as on RampMerge-v0 below (gamma 0.99, buffer 100000), the paper's
# settings and budget otherwise (4000 episodes of the scripted PD's mean length, 127 steps: 500k steps), and the
# learning rate 1e-3 decayed linearly to 0 over the run (as on the lane change).
# Seeds 0/1/2, 12 checkpoints x 100 scenarios, safe-merge success at 500k steps: 94/86/92 % with lin_1e-3,
# 75/93/92 % with the constant 1e-3 (seed 0 was at 92 % at 417k and 458k and drifted to 75 %), 0 % collisions in
# every run (README results).
RampMerge-v1: &ramp_merge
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

# QuadQ on RampMerge-v0 with two changes (gamma 0.99, buffer 100000), the paper's budget otherwise.
# With the paper config (gamma 0.95) QuadQ converges to the zero action: by 133k steps a_max of the PID network is 0
# and every checkpoint's test return is -234.16 (seed 0, 400k steps, 12 checkpoints x 100 scenarios): merging by the
# lane-centre controller at the ramp speed succeeds in all 100 test scenarios with the paper's sparse traffic, and
# the time saved by accelerating pays only ~5 s later, beyond the 2 s horizon of gamma 0.95 at 10 Hz.
# With gamma 0.99 and buffer 100000, before the mu saturation guard: seed 0 learned (test return -234.3 -> -189.8)
# and seed 1 collapsed to the zero action by its first checkpoint (a_max pre-activation -60). With the guard
# (mu_preactivation_bound=5, the default), 12 checkpoints x 100 scenarios, seeds 0/1/2: 98/99/97 % success,
# 0 % collisions at 400k steps, test return -235.0 -> -206.2, -238.0 -> -196.8, -222.8 -> -186.8.
RampMerge-v0:
  <<: *ramp_merge
  n_timesteps: 400000
  learning_rate: !!float 1e-3  # the constant rate of the results above

# The joint tasks (both directions learned, issue 17): the tuned settings of the task each one extends (gamma 0.99,
# buffer 100000, the rate decayed linearly over the run). Budgets 400k (lane change) and 600k (merge) steps: with
# 200k / 300k (seed 0, 12 checkpoints x 100 scenarios) QuadQ ended at 43 % success on the lane change (57 % timeouts:
# it sped up to v_ref but settled into the target lane too slowly; still rising when the rate reached 0) and 82 % on
# the merge (0 % collisions on both). With 400k / 600k the runs are no better: 86 % (133k) and 78 % (150k) at
# their best checkpoints, 28 % and 43 % at the last, swinging by 30-60 points between checkpoints; these settings do
# not learn the joint tasks stably (docs/results/README.md, docs/results/joint_200k_300k and joint).
LaneChangeJoint-v0:
  n_timesteps: 400000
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

RampMergeJoint-v0:
  <<: *ramp_merge
  n_timesteps: 600000
