!!python/object/apply:collections.OrderedDict
- - - batch_size
    - 64
  - - buffer_size
    - 100000
  - - exploration_fraction
    - 0.5
  - - exploration_noise_final_std
    - 0.02
  - - exploration_noise_std
    - 0.1
  - - gamma
    - 0.999
  - - gradient_steps
    - 2
  - - learning_rate
    - lin_5e-4
  - - learning_starts
    - 100
  - - mirror_augmentation
    - false
  - - n_steps
    - 10
  - - n_timesteps
    - 200000
  - - policy
    - QuadQPolicy
  - - policy_kwargs
    - excluded_features:
        control_error_rate:
        - 3
        observation:
        - 1
        - 12
        - 13
      pid_a_max_min:
      - 0.5
      - 0.0
      pid_rate_mask:
      - 1
      - 1
      - 1
      - 0
      pid_t_trs_groups:
      - 0
      - 0
      - 1
      - 2
      pid_t_trs_max:
      - 2.0
      - 2.0
      - null
      - null
      twin_value: true
  - - pretrain_steps
    - 1000
  - - target_update_interval
    - 1
  - - tau
    - 0.005
