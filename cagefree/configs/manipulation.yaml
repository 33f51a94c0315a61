# Object manipulation with unknown mass properties (thesis §3.4.2). Spec: shared/spec/manipulation.md.
# env: keys of cagefree.models.manipulation.ManipulationParams; agents run on the belief id.
# agents: the authors' settings (reference_code_facts.md §2.6, §2.7).
env_id: cagefree/ObjectManipulationBelief-v0
env: {}
agents:
  sacbp: {horizon_s: 2.0, num_samples: 10, epsilon: 0.04, tcalc: 0.15}
  mcts_dpw: {depth: 10, n_iterations: 240, exploration_constant: 100.0, k_action: 8.0, alpha_action: 0.2,
             k_state: 8.0, alpha_state: 0.2, discount: 1.0, grid_points: 7, rollout: model, batch_size: 24}
  position_controller: {}
  # T-LQG (reference_code_facts.md §2.7): N = 10 steps of 0.2 s, dth = 25, the position controller's roll-out as
  # the initial guess of every solve, online Ipopt limits for every solve as the authors' figure runs
  tlqg: {horizon_steps: 10, kl_threshold: 25.0, initial_guess: nominal, warm_start: false, offline_solves: none,
         online_max_iter: 50, online_max_cpu_time: 0.2, offline_max_iter: 3000, offline_max_cpu_time: 250.0,
         scale_process_noise: false}
  belief_ilqg: {horizon_steps: 100, max_evaluations: 400}   # offline over 20 s from the first belief, P-controller
                                                      # start (§2.7); converges in 167, the cap bounds it
reports: cagefree.reports.manipulation   # FIGURES: the experiments' `figure:`
summary_columns:  # {key: episode row key, title ({final_time}: steps run × dt), format: mean_std | count | median}
  - {key: residual_norm_t5, title: "residual norm t=5 s", format: mean_std}
  - {key: residual_norm_t10, title: "t=10 s", format: mean_std}
  - {key: residual_norm_t15, title: "t=15 s", format: mean_std}
  - {key: residual_norm_final, title: "t={final_time:g} s (final)", format: mean_std}
  - {key: is_success, title: "successes", format: count}
  - {key: return, title: return, format: mean_std, digits: 1}
  - {key: step_time_median, title: "step time median (s)", format: median}
  - {key: step_time_p95, title: "step time p95 (s)", format: median}
experiments:
  fig3_3:     # residual norm vs time (mean ± std) and planner time per update vs tcalc = 0.15 s
    figure: fig3_3
    runs:
      - {label: "SACBP", agent: sacbp}
      - {label: "MCTS-DPW", agent: mcts_dpw}
      - {label: "T-LQG", agent: tlqg}
      - {label: "Belief iLQG", agent: belief_ilqg}
      - {label: "Position controller", agent: position_controller}
  single_runs:  # one run per planner: the plate's path and the parameter estimates with ±2σ bands
    figure: single_runs
    record_trajectories: true
    trajectory_seed: 0
    runs:
      - {label: "SACBP", agent: sacbp}
      - {label: "MCTS-DPW", agent: mcts_dpw}
# `cagefree leaderboard` (schema in cagefree/leaderboard.py): Fig 3.3's residual norm at the end of the episode.
leaderboard:
  metric: {key: residual_norm_final, title: "residual norm (final)", better: lower}
  runs:
    - {label: "SACBP", agent: sacbp}
    - {label: "MCTS-DPW", agent: mcts_dpw}
    - {label: "T-LQG", agent: tlqg}
    - {label: "Position controller", agent: position_controller}
    - {label: "Random", agent: random}
  quick: {episodes: 2, max_steps: 25}
  full: {episodes: 20, max_steps: null}
