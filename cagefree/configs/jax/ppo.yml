# JAX-native PPO (rejax) on the functional envs, keyed by env id: read by `cagefree train` (trainer jax,
# cagefree.training.functional). total_timesteps and eval_freq are env steps per seed; every other key is
# rejax.PPO's. Each starts from RL Zoo's tuned PPO for the closest classic task (named per entry: gamma,
# lambda, clip, learning rate, network), laid out PureJaxRL's way (many envs, short rollouts, few epochs),
# which is what makes one jit-compiled update pay on a CPU. Observations and rewards are normalised with
# running statistics (the belief ids' observations are unbounded); the statistics ship with the policy.
cagefree/PedestrianCrossing-v0:   # RL Zoo ppo MountainCarContinuous-v0 / Pendulum-v1 (continuous, 2-D action, dense cost)
  total_timesteps: 1500000
  eval_freq: 100000
  num_envs: 64
  num_steps: 64
  num_epochs: 4
  num_minibatches: 4
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [64, 64], activation: tanh}
cagefree/RangeOnlyTrackingBelief-v0:   # RL Zoo ppo LunarLanderContinuous-v3 (long episodes, continuous): gamma 0.999 -> 0.99 (200-step episodes)
  total_timesteps: 2000000
  eval_freq: 100000
  num_envs: 64
  num_steps: 100
  num_epochs: 4
  num_minibatches: 4
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.98
  clip_eps: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [128, 128], activation: tanh}
cagefree/ObjectManipulationBelief-v0:   # RL Zoo ppo Pendulum-v1 (short episodes, continuous, quadratic cost)
  total_timesteps: 6000000
  eval_freq: 300000
  anneal_lr: true   # constant 3e-4 left the seeds' returns jittering by 5-14 around a flat mean after 3M
  num_envs: 64
  num_steps: 40
  num_epochs: 4
  num_minibatches: 4
  learning_rate: 0.0003
  gamma: 0.95
  gae_lambda: 0.95
  clip_eps: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [128, 128], activation: tanh}
cagefree/CrowdNavigation-v0:   # RL Zoo ppo BipedalWalker-v3 (continuous, obstacles to avoid): the synthetic crowd
  total_timesteps: 6000000
  eval_freq: 300000
  num_envs: 64
  num_steps: 64
  num_epochs: 4
  num_minibatches: 4
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [128, 128], activation: tanh}
cagefree/CrowdIntersection-v0:   # as CrowdNavigation-v0 (RL Zoo ppo BipedalWalker-v3)
  total_timesteps: 3000000
  eval_freq: 150000
  num_envs: 64
  num_steps: 64
  num_epochs: 4
  num_minibatches: 4
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [128, 128], activation: tanh}
cagefree/MotionCommunicationBelief-v0:   # RL Zoo ppo LunarLander-v3 (discrete, 35 actions here): ent_coef 0.01
  total_timesteps: 1800000
  eval_freq: 90000
  num_envs: 64
  num_steps: 30
  num_epochs: 4
  num_minibatches: 4
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_eps: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize_observations: true
  normalize_rewards: true
  agent_kwargs: {hidden_layer_sizes: [128, 128], activation: tanh}
