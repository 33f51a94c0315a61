# JAX-native SAC (rejax) on the functional envs with Box actions, keyed by env id: read by `cagefree train`
# (trainer jax, cagefree.training.functional). total_timesteps and eval_freq are env steps per seed; every other
# key is rejax.SAC's. From RL Zoo's SAC defaults for continuous control (Pendulum-v1 / LunarLanderContinuous-v3:
# lr 3e-4 (7.3e-4 for LunarLander), batch 256, gamma 0.99, tau 0.005 (polyak 0.995), 256x256 ReLU, automatic
# entropy), with 16 envs stepped per update and 2 gradient steps per update (a replay ratio of 1/8) and
# 128x128 networks, which keeps the budget affordable on 2 CPU cores (about 3 ms per gradient step and seed).
cagefree/PedestrianCrossing-v0:
  total_timesteps: 1000000
  eval_freq: 50000
  num_envs: 16
  num_epochs: 2
  buffer_size: 300000
  fill_buffer: 5000
  batch_size: 256
  learning_rate: 0.0003
  gamma: 0.99
  polyak: 0.995
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [128, 128], activation: relu}
cagefree/RangeOnlyTrackingBelief-v0:
  total_timesteps: 300000
  eval_freq: 10000
  num_envs: 16
  num_epochs: 2
  buffer_size: 100000
  fill_buffer: 5000
  batch_size: 256
  learning_rate: 0.0003
  gamma: 0.99
  polyak: 0.995
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [128, 128], activation: relu}
cagefree/ObjectManipulationBelief-v0:
  total_timesteps: 100000
  eval_freq: 10000
  num_envs: 16
  num_epochs: 2
  buffer_size: 100000
  fill_buffer: 5000
  batch_size: 256
  learning_rate: 0.0003
  gamma: 0.95
  polyak: 0.995
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [128, 128], activation: relu}
cagefree/CrowdNavigation-v0:
  total_timesteps: 300000
  eval_freq: 15000
  num_envs: 16
  num_epochs: 2
  buffer_size: 300000
  fill_buffer: 5000
  batch_size: 256
  learning_rate: 0.0003
  gamma: 0.99
  polyak: 0.995
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [128, 128], activation: relu}
cagefree/CrowdIntersection-v0:
  total_timesteps: 600000
  eval_freq: 20000
  num_envs: 16
  num_epochs: 2
  buffer_size: 100000
  fill_buffer: 5000
  batch_size: 256
  learning_rate: 0.0003
  gamma: 0.99
  polyak: 0.995
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [128, 128], activation: relu}
