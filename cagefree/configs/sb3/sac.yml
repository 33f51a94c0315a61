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
cagefree/RangeOnlyTrackingBelief-v0:   # RL Zoo sac defaults for continuous control (LunarLanderContinuous-v3 / Pendulum-v1)
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_envs: 1
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256])"
cagefree/ObjectManipulationBelief-v0:   # RL Zoo sac defaults for continuous control (LunarLanderContinuous-v3 / Pendulum-v1)
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_envs: 1
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256])"
cagefree/CrowdNavigation-v0:   # RL Zoo sac defaults for continuous control (LunarLanderContinuous-v3 / Pendulum-v1)
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_envs: 1
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256])"
cagefree/CrowdIntersection-v0:   # RL Zoo sac defaults for continuous control (LunarLanderContinuous-v3 / Pendulum-v1)
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_envs: 1
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256])"
cagefree/HighwayFast-v0:   # RL Zoo sac defaults on highway-env's own (relative, normalised) observation, continuous actions
  n_timesteps: !!float 5e4   # the last fifth moved 0.16 against a 0.41 seed spread (20k: 4.5 against 1.6, still rising)
  policy: MlpPolicy
  env_kwargs: "dict(config={'observation': 'relative'})"
  n_envs: 1
  learning_rate: !!float 3e-4
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.9
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256])"
