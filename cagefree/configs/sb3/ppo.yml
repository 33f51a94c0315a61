# RL-Zoo-style PPO hyper-parameters keyed by env id (scripts/train_sb3.py --algo ppo).
cagefree/PedestrianCrossing-v0:
  policy: MlpPolicy
  n_envs: 4
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64]}
