!!python/object/apply:collections.OrderedDict
- - - batch_size
    - 64
  - - buffer_size
    - 100000
  - - env_kwargs
    - config:
        reward_weights:
          action: 0.24552259092329837
          gap_distance: 0.002357873072646738
          time: 0.03108171348861197
  - - exploration_fraction
    - 0.5
  - - exploration_noise_final_std
    - 0.02
  - - exploration_noise_std
    - 0.1
  - - gamma
    - 0.99
  - - gradient_steps
    - 2
  - - learning_rate
    - lin_1e-3
  - - learning_starts
    - 100
  - - n_steps
    - 10
  - - n_timesteps
    - 500000
  - - policy
    - QuadQPolicy
  - - policy_kwargs
    - 'dict(twin_value=True, pid_rate_mask=[1, 0], excluded_features={''observation'':
      [1], ''control_error_rate'': [1]})'
  - - pretrain_steps
    - 1000
  - - target_update_interval
    - 1
  - - tau
    - 0.005
