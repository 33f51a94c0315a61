# SAC hyper-parameters keyed by env id, in RL Zoo's format: usable as
# `python -m rl_zoo3.train --algo sac --env cagefree/PedestrianCrossing-v0 --gym-packages cagefree --conf-file
# cagefree/configs/sb3/sac.yml`, and read by scripts/train_sb3.py --algo sac (cagefree.training).
cagefree/PedestrianCrossing-v0:
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  n_envs: 1
  learning_rate: !!float 3e-4
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[128, 128])"
