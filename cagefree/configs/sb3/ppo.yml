# PPO hyper-parameters keyed by env id, in RL Zoo's format: usable as
# `python -m rl_zoo3.train --algo ppo --env cagefree/PedestrianCrossing-v0 --gym-packages cagefree --conf-file
# cagefree/configs/sb3/ppo.yml`, and read by scripts/train_sb3.py --algo ppo (cagefree.training).
cagefree/PedestrianCrossing-v0:
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  n_envs: 4
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"
cagefree/ObjectManipulationBelief-v0:   # about 10 minutes on 2 CPU cores; rewards scaled (VecNormalize)
  n_timesteps: !!float 5e5
  policy: MlpPolicy
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  n_envs: 8
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[128, 128])"
cagefree/CrowdNavigation-v0:   # the synthetic crowd (default scene); about 10 minutes on 2 CPU cores
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  n_envs: 8
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[128, 128])"
cagefree/MotionCommunicationBelief-v0:   # about 10 minutes on 2 CPU cores (~290 env steps/s: the MHEKF step and the LM reset)
  n_timesteps: !!float 1.5e5
  policy: MlpPolicy
  n_envs: 8
  n_steps: 128
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.01
  policy_kwargs: "dict(net_arch=[128, 128])"
cagefree/RangeOnlyTrackingBelief-v0:   # RL Zoo ppo LunarLanderContinuous-v3 layout; beliefs are unbounded: VecNormalize
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  n_envs: 16
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.98
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[128, 128])"
cagefree/CrowdIntersection-v0:   # as CrowdNavigation-v0 (RL Zoo ppo BipedalWalker-v3 layout)
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  n_envs: 8
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[128, 128])"
cagefree/HighwayFast-v0:   # highway-env's own PPO recipe (scripts/sb3_highway_ppo.py) on its own observation and actions
  n_timesteps: !!float 3e4
  policy: MlpPolicy
  env_kwargs: "dict(config={'observation': 'relative', 'action': 'discrete_meta'})"   # normalised relative Kinematics, DiscreteMetaAction
  n_envs: 6
  n_steps: 128
  batch_size: 64
  n_epochs: 10
  gamma: 0.8
  learning_rate: !!float 5e-4
  policy_kwargs: "{'net_arch': {'pi': [256, 256], 'vf': [256, 256]}}"
