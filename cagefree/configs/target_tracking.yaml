# Range-only multi-target tracking (thesis §3.4.1). Spec: shared/spec/target_tracking.md.
# env: keys of cagefree.models.target_tracking.TargetTrackingParams; agents run on the belief id.
env_id: cagefree/RangeOnlyTrackingBelief-v0
reports: cagefree.reports.target_tracking   # FIGURES: the experiments' `figure:`
env: {}
agents:
  sacbp: {horizon_s: 2.0, num_samples: 10, epsilon: 0.16, tcalc: 0.15}
  mcts_dpw: {depth: 10, n_iterations: 25, exploration_constant: 10.0, k_action: 10.0, alpha_action: 0.3,
             k_state: 3.0, alpha_state: 0.1, discount: 1.0, grid_points: 5}
  greedy: {}
  # T-LQG (reference_code_facts.md §1.6): N = 10 steps of 0.2 s, dth = 1e6, the unit-norm gradient controller's
  # roll-out as the initial guess of every solve, online Ipopt limits for every solve as the authors' figure runs
  tlqg: {horizon_steps: 10, kl_threshold: 1000000.0, initial_guess: gradient, gradient_speed: 1.0, warm_start: false,
         offline_solves: none, online_max_iter: 50, online_max_cpu_time: 0.2, offline_max_iter: 3000,
         offline_max_cpu_time: 250.0, scale_process_noise: false}
  # ergodic exploration (not in the thesis' code: our settings, reasons in docs/agents.md "Ergodic exploration")
  ergodic: {horizon_s: 20.0, basis_size: 10, grid_cells: 40, ergodic_weight: 100.0, control_weight: 1.0,
            barrier_weight: 100.0, iterations: 30, backtracks: 20, replan_every: 1, warm_start: true, memory: 0.0}
summary_columns:  # {key: episode row key, title ({final_time}: steps run × dt), format: mean_std | count | median}
  - {key: worst_entropy_t50, title: "worst entropy t=50 s", format: mean_std}
  - {key: worst_entropy_t100, title: "t=100 s", format: mean_std}
  - {key: worst_entropy_t150, title: "t=150 s", format: mean_std}
  - {key: worst_entropy_final, title: "t={final_time:g} s (final)", format: mean_std}
  - {key: return, title: return, format: mean_std, digits: 1}
  - {key: step_time_median, title: "step time median (s)", format: median}
  - {key: step_time_p95, title: "step time p95 (s)", format: median}
experiments:
  fig3_1:     # worst entropy vs time (mean ± std) and planner time per update vs tcalc = 0.15 s
    figure: fig3_1
    runs:
      - {label: "SACBP", agent: sacbp}
      - {label: "Greedy", agent: greedy}
      - {label: "MCTS-DPW", agent: mcts_dpw}
      - {label: "T-LQG", agent: tlqg}
      - {label: "Ergodic", agent: ergodic}
      - {label: "Random walk", agent: random}
  fig3_2:     # one run per method: robot path, target paths, 99% error ellipses at the end
    figure: fig3_2
    record_trajectories: true
    trajectory_seed: 0
    runs:
      - {label: "SACBP", agent: sacbp}
      - {label: "Greedy", agent: greedy}
      - {label: "MCTS-DPW", agent: mcts_dpw}
# `cagefree leaderboard` (schema in cagefree/leaderboard.py): Fig 3.1's worst entropy at the end of the episode.
leaderboard:
  metric: {key: worst_entropy_final, title: "worst entropy (final)", better: lower}
  runs:
    - {label: "SACBP", agent: sacbp}
    - {label: "Greedy", agent: greedy}
    - {label: "MCTS-DPW", agent: mcts_dpw}
    - {label: "T-LQG", agent: tlqg}
    - {label: "Ergodic", agent: ergodic}
    - {label: "Random walk", agent: random}
  quick: {episodes: 2, max_steps: 50}
  full: {episodes: 20, max_steps: null}
