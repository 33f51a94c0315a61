# RL-Zoo-style SAC hyper-parameters keyed by env id (scripts/train_sb3.py --algo sac).
cagefree/PedestrianCrossing-v0:
  policy: MlpPolicy
  n_envs: 1
  learning_rate: 3.0e-4
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [128, 128]}
