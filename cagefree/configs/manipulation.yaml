# Object manipulation with unknown mass properties (thesis §3.4.2). Spec: shared/spec/manipulation.md.
# env: keys of cagefree.models.manipulation.ManipulationParams; agents run on the belief id.
# agents: the authors' settings (reference_code_facts.md §2.6, §2.7).
env_id: cagefree/ObjectManipulationBelief-v0
env: {}
agents:
  sacbp: {horizon: 2.0, num_samples: 10, epsilon: 0.04, tcalc: 0.15}
  mcts_dpw: {depth: 10, n_iterations: 240, exploration_constant: 100.0, k_action: 8.0, alpha_action: 0.2,
             k_state: 8.0, alpha_state: 0.2, discount: 1.0, grid_points: 7, rollout: model}
  position_controller: {}
