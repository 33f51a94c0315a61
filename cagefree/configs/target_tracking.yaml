# Range-only multi-target tracking (thesis §3.4.1). Spec: shared/spec/target_tracking.md.
# env: keys of cagefree.models.target_tracking.TargetTrackingParams; agents run on the belief id.
env_id: cagefree/RangeOnlyTrackingBelief-v0
env: {}
agents:
  sacbp: {horizon: 2.0, num_samples: 10, epsilon: 0.16, tcalc: 0.15}
  mcts_dpw: {depth: 10, n_iterations: 25, exploration_constant: 10.0, k_action: 10.0, alpha_action: 0.3,
             k_state: 3.0, alpha_state: 0.1, discount: 1.0, grid_points: 5}
  greedy: {}
summary_columns: [worst_entropy_t50, worst_entropy_t100, worst_entropy_t150, worst_entropy_final]
experiments:
  fig3_1:     # worst entropy vs time (mean ± std) and planner time per update vs tcalc = 0.15 s
    runs:
      - {label: "SACBP", agent: sacbp}
      - {label: "Greedy", agent: greedy}
      - {label: "MCTS-DPW", agent: mcts_dpw}
      - {label: "Random walk", agent: random}
  fig3_2:     # one run per method: robot path, target paths, 99% error ellipses at the end
    trajectory_seed: 0
    runs:
      - {label: "SACBP", agent: sacbp}
      - {label: "Greedy", agent: greedy}
      - {label: "MCTS-DPW", agent: mcts_dpw}
