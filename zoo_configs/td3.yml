# TD3 hyperparameters for the RL Zoo: `python train.py --algo td3 --env ENV`.

# rl-zoo3's own tuned Pendulum-v1 entry, unchanged.
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  gamma: 0.98
  buffer_size: 200000
  learning_starts: 10000
  noise_type: 'normal'
  noise_std: 0.1
  gradient_steps: 1
  train_freq: 1
  learning_rate: !!float 1e-3
  policy_kwargs: "dict(net_arch=[400, 300])"
