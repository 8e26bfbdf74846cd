# QuadQ with the sample-efficiency options on (issue 16): the config of `compare --algos quadq-fast` and of its
# ablations (quadq-fast-no-nstep, quadq-fast-no-twin, quadq-fast-1-gradient-step, and quadq-fast-constant-noise on the
# merge / quadq-fast-noise-decay on the lane change, the other task's noise schedule), or
#   python train.py --algo quadq --env RampMerge-v1 --conf-file zoo_configs/quadq_fast.yml
#
# The lane change, first in a pilot (docs/results/sample_efficiency_pilot: 60k steps,
# 12 x 100 checkpoints; one seed for three of the ablations). First checkpoint at >= 90 % success, by seed:
#   this file then (noise decay)        never, 20k, 5k, 35k, 5k    last checkpoint 59, 99, 97, 99, 88 %
#   without twin V (quadq-fast-no-twin) 5k, 5k, 10k, 5k, never     last checkpoint 92, 94, 99, 95, 71 %
#   quadq_tuned.yml (no option)         25k, 50k, 45k              last checkpoint 100, 100, 95 %
#   SAC (zoo_configs/sac.yml), gamma 0.95 / 0.99  55k, 60k / 30k, 45k, 35k
#   seed 0 only: 1-step returns 45k, 1 gradient step never (51 %), constant noise 5k.
# So on the lane change the options cut the steps to 90 % from a median 45k to 5k-12.5k on the seeds that get
# there, but one seed in five of each variant never does (it settles on a policy that fails part of the changes);
# with these seeds no single option can be credited. Then the 5-seed study (docs/results/lane_change_60k, 60k steps):
# with this entry (constant noise) first >= 90 % at 25k, 15k, 10k, 15k, 20k and last checkpoint 100, 100, 100, 100,
# 99 %; with the merge's noise decay (quadq-fast-noise-decay, this entry until 1f061d1) 50k, 25k, 5k, never, never
# and 96, 89, 100, 63, 41 % (the two low seeds fail the changes to one side); SAC gamma 0.99 30k, never, 45k, 50k,
# 40k and 94, 86, 95, 98, 95 %; quadq_tuned.yml (quadq-tuned, none of the options) 15k, 40k, 55k, never, 40k and 99,
# 100, 99, 86, 100 %, with a lower RMS jerk (0.99 against 1.58 m/s^3; SAC 1.57).
# The merge keeps the decay: there constant noise was worse on 2 of 3 seeds.
# Those lane figures are with heads that read the last yaw acceleration (quadq-fast-sighted); blind to it (the fifth
# option below; docs/results/lane_change_60k, seeds 0-4): first >= 90 % at 20k, 20k, 15k, 15k, 30k (median 20k
# against 15k), last checkpoint 99, 100, 100, 100, 98 %, RMS jerk 1.61, 1.10, 1.71, 1.51, 1.33 (1.45 against 1.58
# m/s^3; SAC gamma 0.99 1.57).
# The lane change's options off against the lane entry (docs/results/ablations_lane_change, 60k steps, seeds 0-2, 1
# gradient step and the entry 0-4, one machine; the entry 99, 100, 100, 100, 98 %, 90 % first at 20k, 20k, 15k,
# 15k, 30k, RMS jerk 1.43): 1-step returns 88, 83, 100 % (90 % first at 40k, 45k, 35k; 9 % timeouts); one V head
# 100, 99, 100 % (5k, 15k, 40k; P(this > it) 0.61 on the test return); 1 gradient step 100, 97, 99, 99, 89 % (5k, 5k,
# 20k, 5k, 15k; RMS jerk 1.13; P(this > it) 0.40; 1.6x the training steps/s). The lane keeps 2 gradient steps for
# the end: every seed >= 98 % against one at 89 %; gradient_steps: 1 is the smoother, cheaper choice.
# RampMerge-v1 (docs/results/sample_efficiency_merge: 100k steps, 12 x 100 checkpoints, seeds 0-2): last checkpoint
# 87, 84, 80 % (first >= 90 %: 66.7k, never, never), against 40, 59, 80 % for quadq_tuned.yml and 37, 32, 31 % for
# SAC (zoo_configs/sac.yml, never above 49 %) at the same budget (TD3 / DDPG: 25 / 27 %); no collisions.
# One option off at a time there (docs/results/ablations_merge, seeds 0, 1, 2), last checkpoint:
#   1-step returns 42, 91, 96 %   one V head 60, 86, 71 %   1 gradient step 35, 80, 94 %   constant noise 68, 48, 89 %
# against 87, 84, 80 % with all four: pooled 84 % against 68-76 % (P(this > ablation) 0.62-0.72), but each option
# is needed on one or two seeds of three, not on all; without 3-step returns the RMS jerk is higher on all three
# seeds (2.83, 17.16, 7.18 against 2.62, 3.55, 4.48 m/s^3). Seeds 3-4 (docs/results/merge_100k): 76, 68 % against
# 67, 61 % (quadq_tuned.yml) and 48, 37 % (SAC); over five seeds 79 / 61 / 37 %, RMS jerk 3.89 against SAC's 2.32.
# SAC at gamma 0.99 (compare's sac-gamma-0.99, merge_100k, seeds 0-2): 88, 90, 90 %, 90 % first at 83.3k, 100k, 66.7k,
# RMS jerk 2.50: ahead of this entry on the merge (P(this > it) 0.40); the lead above was SAC's gamma 0.95.
# The figures so far are of this entry with heads that read the ego's last acceleration (compare's
# quadq-fast-hard-target-3-step-sighted now: its policy_kwargs dict(twin_value=True)). Its jerk is a learned
# step-to-step alternation (docs/results/README.md, "Where the merge's alternation comes from"); with the heads blind to
# a_{t-1} (the fifth option below; merge_100k, seeds 0-4): last checkpoint 62, 81, 81, 73, 88 % (77 % against 79 %), RMS
# jerk 1.78, 2.46, 4.28, 2.23, 1.62 (2.47 against 3.89 m/s^3; SAC gamma 0.99: 2.50), reversals of the acceleration ~0.10
# of steps against 0.22-0.35. Batch 256 (quadq-fast-hard-target-3-step-batch-256 now, merge_100k, seeds 1-4) did not
# help the blind heads: 80, 76, 77, 76 % against 81, 81, 73, 88 %, RMS jerk 2.20 against 2.65 on those seeds, 75 against
# 118 training steps/s (more load beside them); with the sighted heads it raised success (seeds 3, 4: 93, 81 % against
# 76, 68 %) by a full-amplitude alternation (RMS jerk 28.2, 8.0; docs/results/batch256_merge_pilot).
# Those merge figures (blind heads) are with a hard target copy every 1000 gradient steps and 3-step returns (compare's
# quadq-fast-hard-target-3-step). With Polyak targets and 10-step returns (the sixth and seventh options below, this
# entry since 6fdabad; merge_100k, seeds 0-4): last checkpoint 89, 93, 90, 92, 85 % (90 % [88, 92] against 77 %),
# first >= 90 % at 8.3k, 33.3k, 16.7k, 25k, never (median 20.8k on 4/5 against 91.7k on 1/5), RMS jerk 2.01, 2.25,
# 3.21, 2.09, 1.97 (2.31). Against SAC gamma 0.99's five seeds (88, 90, 90, 99, 95 %, 92 % [91, 94]; 90 % first at a
# median 66.7k on 5/5; RMS jerk 2.21): P(this > SAC gamma 0.99) 0.49 [0.46, 0.53] (0.63 against its seeds 0-2 alone),
# jerk 4.5 % higher; 3.5 against 25.6 min of training to 90 %. Of its 51 failed final test episodes 18 are
# merge_failed (it accelerates past the gap and reaches the end of the lane unmerged) against SAC's 3 of 38.
# Each alone, same budget: Polyak with 3-step returns (quadq-fast-3-step) 79, 56 % on seeds 0, 3 (against 62, 73 %);
# 10-step returns with the hard copy (quadq-fast-hard-target) 79, 93, 87 % on seeds 0, 1, 3 (90 % first: never, 25k,
# 58.3k) against 89, 93, 92 % with both (8.3k, 33.3k, 25k): the longer returns carry most of the gain, Polyak adds
# 0-10 points and an earlier 90 % on two seeds of three, and alone it hurts seed 3. Tried on seed 0 and not
# adopted (before Polyak / 10-step): a constant learning rate 1e-3 69 %, gamma 0.995 59 % (against 62 %).
# Tried and not adopted with this entry: 20-step returns (docs/results/nstep20_merge_pilot, seeds 0, 1) 87, 93 %
# against 89, 93 %, 90 % first at 50k, 75k against 8.3k, 33.3k.
# Each option off against this entry (docs/results/ablations_merge_polyak, seeds 0-2, 1 gradient step also 3-4; this
# entry 89, 93, 90, 92, 85 %, RMS jerk 2.31): 1-step returns 63, 68, 73 % (never 90 %); one V head 87, 80, 88 %;
# 1 gradient step 92, 95, 83, 80, 81 % (90 % on 2 of 5 seeds); heads reading a_{t-1} 87, 86, 92 % at RMS jerk 5.60;
# constant noise 91, 90, 93, 86, 91 % (90 % [88, 92] as this entry, IQM return -121.1 against -120.4, P(this > it)
# 0.51, RMS jerk 2.40, P(it > SAC gamma 0.99) 0.46 against 0.49): level, so the decay below stays.
#
# Each entry is the entry of zoo_configs/quadq_tuned.yml for the same env (its settings and budget, measured there),
# with four options added at values picked as plausible, not tuned, a fifth from the analysis above, and on the merge
# a sixth and seventh from a pilot (above):
# - n_steps: 3           3-step returns (0.3 s at 10 Hz), cut at episode ends and timeouts;
# - gradient_steps: 2    two updates per env step (pretrain_steps counts gradient steps: 1000 of them now end 500
#                        env steps after learning_starts);
# - policy_kwargs twin_value=True    two V heads, the TD target bootstrapping from their minimum;
# - exploration_noise_final_std: 0.02 with exploration_fraction: 0.5 (RampMerge-v1 only)    the noise std decays
#                        linearly from the tuned 0.1 to 0.02 over the first half of the run, then stays there;
# - RampMerge-v1: policy_kwargs pid_rate_mask=[1, 0] and excluded_features={'observation': [1],
#                        'control_error_rate': [1]}    no head reads the ego's last acceleration (long_acc, and the
#                        speed-error rate, the slot's acceleration minus a_{t-1}), nor does eq. 6's D term on it;
#   LaneChange-v0: excluded_features={'observation': [5]}    no head reads the last yaw acceleration (its control-error
#                        rates are the lateral speed and its error, which the action does not hold).
# - RampMerge-v1 only: tau: 0.005 with target_update_interval: 1, and n_steps: 10    Polyak averaging of the target
#                        network after every gradient step instead of a hard copy every 1000, and 10-step returns (1 s)
#                        instead of 3; together better than either alone (above).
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
  policy_kwargs: "dict(twin_value=True, excluded_features={'observation': [5]})"
  # Constant noise: no exploration_noise_final_std (the fraction is quadq-fast-noise-decay's, the merge's schedule).
  exploration_fraction: 0.5

RampMerge-v1:
  n_timesteps: 500000
  policy: 'QuadQPolicy'
  learning_rate: lin_1e-3
  buffer_size: 100000
  learning_starts: 100
  batch_size: 64
  gamma: 0.99
  # Polyak targets with 10-step returns (the sixth and seventh options; together, not alone: see above).
  tau: 0.005
  target_update_interval: 1
  pretrain_steps: 1000
  exploration_noise_std: 0.1
  n_steps: 10
  gradient_steps: 2
  policy_kwargs: "dict(twin_value=True, pid_rate_mask=[1, 0], excluded_features={'observation': [1], 'control_error_rate': [1]})"
  exploration_noise_final_std: 0.02
  exploration_fraction: 0.5

# The joint tasks (issue 17): quadq_tuned.yml's joint entries with the merge's levers above on (two V heads, 10-step
# returns, Polyak targets, 2 gradient steps, the noise decay) and the blind heads carried over axis by axis: no head
# reads a_{t-1} of either axis (long_acc, yaw_acceleration, acceleration), nor the rate of the speed-error channel
# that feeds a_lg (that rate is the last a_lg itself), whose derivative term eq. 6 drops too. Measured at 200k steps,
# 12 x 100 checkpoints (docs/results/joint_fast, joint_merge_lr_5e-4); first, without the mirror below:
#   LaneChangeJoint-v0, seeds 0-2: last checkpoint 81, 63, 74 % (best 87, 63, 74 %), 0 % collisions, the rest
#     timeouts (the change does not settle laterally in time); quadq_tuned.yml gave 43 % on seed 0, with twin V,
#     3-step returns and Polyak targets 73 %.
#   RampMergeJoint-v0, seed 0: with the merge's lin_1e-3 85 % at 50k, then 49-60 % from 83k on (merge_failed and
#     offroad growing); with the lane change's lin_5e-4 56-75 % from 50k on and 73 % at the end, so the entry shares
#     the lane change's settings below; seeds 1 and 2 at lin_5e-4 end at 77 and 78 % (0 % collisions).
#   Tried and not adopted (docs/results/README.md): w_s2 0.25 on the lane change (73 % pooled, as at 0.05), heads at
#     [256, 256] (lane seed 1 43 %, merge seed 0 3 % at 83k), 300k steps on the lane change (seeds 1, 2: 84, 30 %),
#     constant noise (lane seeds 0-2 56, 92, 78 %, pooled 75 % against 73 %; merge seed 0 72 %), constant noise with
#     mu_preactivation_bound 2 (lane seed 0 76 %). The lane change's failures are changes to one side, set in the first
#     17k steps (docs/results/README.md, "The joint lane change with constant noise").
#   Then mirror augmentation on the lane change (mirror_augmentation below; docs/results/joint_mirror, code cd2867b):
#     last checkpoint 99, 97, 97 % (98 % [96, 99] pooled, 0 % collisions, 90 % first at 50k, 50k, 66.7k), both sides
#     alike (left 140 of 142, right 137 of 141 changes), RMS jerk 3.98 against 5.52 m/s^3; compare's
#     quadq-fast-no-mirror is the entry before it. So the lane change meets issue 17's target; the merge does not yet.
LaneChangeJoint-v0: &joint
  n_timesteps: 200000
  policy: 'QuadQPolicy'
  learning_rate: lin_5e-4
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
  policy_kwargs: "dict(twin_value=True, pid_rate_mask=[1, 1, 0, 1], excluded_features={'observation': [1, 5, 37], 'control_error_rate': [2]})"
  exploration_noise_final_std: 0.02
  exploration_fraction: 0.5
  # Each replayed transition mirrored left/right with p = 1/2 (README, "mirror_augmentation"; the merge has no mirror).
  mirror_augmentation: True

RampMergeJoint-v0:
  <<: *joint  # the same settings; only what the heads read differs, and the merge is not its own mirror image
  policy_kwargs: "dict(twin_value=True, pid_rate_mask=[1, 1, 1, 0], excluded_features={'observation': [1, 12, 13], 'control_error_rate': [3]})"
  mirror_augmentation: False
