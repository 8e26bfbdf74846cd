# SAC hyperparameters for the RL Zoo: `python train.py --algo sac --env ENV`.

# rl-zoo3's own tuned Pendulum-v1 entry, unchanged.
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
