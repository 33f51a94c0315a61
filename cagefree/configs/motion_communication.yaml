# Motion-based communication through a monocular camera (thesis chapter 2). Spec: shared/spec/motion_communication.md.
# env: keys of cagefree.models.motion_communication.MotionCommunicationParams; agents run on the belief id.
# class_sampling: seed makes the true class the episode seed mod 3, so 30 seeds give 10 episodes per class.
env_id: cagefree/MotionCommunicationBelief-v0
reports: cagefree.reports.motion_communication   # FIGURES: the experiments' `figure:`
env: {class_sampling: seed}
agents:   # Table 2.1 and §2.6.1
  mcts_dpw: {depth: 3, n_iterations: 400, exploration_constant: 10.0, k_action: 10.0, alpha_action: 0.3,
             k_state: 3.0, alpha_state: 0.1, discount: 1.0, rollout: random, batch_size: 10}
  greedy: {samples_per_action: 10}
summary_columns:  # {key: episode row key, title, format: mean_std | count | median}
  - {key: classification_error_final, title: "classification error (final)", format: mean_std}
  - {key: entropy_final, title: "entropy (final, nats)", format: mean_std}
  - {key: attitude_error_final, title: "attitude error (final, rad)", format: mean_std}
  - {key: position_error_final, title: "position error / 4.2 m (final)", format: mean_std}
  - {key: is_success, title: "most probable class correct", format: count}
  - {key: step_time_median, title: "step time median (s)", format: median}
  - {key: step_time_p95, title: "step time p95 (s)", format: median}
experiments:
  fig2_6:     # classification error and entropy vs step, mean over episodes (10 per class with 30 episodes)
    figure: fig2_6
    runs: &comparison
      - {label: "MCTS-DPW", agent: mcts_dpw}
      - {label: "Greedy", agent: greedy}
      - {label: "Random", agent: random}
  fig2_7:     # attitude and normalised position error vs step: the same runs (cached)
    figure: fig2_7
    runs: *comparison
  fig2_8:     # one 100-step MCTS-DPW episode: both pose errors over time
    figure: fig2_8
    env: {max_steps: 100}
    runs:
      - {label: "MCTS-DPW", agent: mcts_dpw, max_episodes: 1}
  # Figs 2.6-2.8 with the truth's process noise at 0.1 × and 0 × Q (the MHEKF still models Q): does the pose
  # error converge, and does MCTS-DPW's lead in classification error depend on the truth's disturbance?
  fig2_6_tenth_q:
    figure: fig2_6
    env: {true_process_noise_scale: 0.1}
    runs: *comparison
  fig2_6_zero_q:
    figure: fig2_6
    env: {true_process_noise_scale: 0.0}
    runs: *comparison
  fig2_7_tenth_q:
    figure: fig2_7
    env: {true_process_noise_scale: 0.1}
    runs: *comparison
  fig2_7_zero_q:
    figure: fig2_7
    env: {true_process_noise_scale: 0.0}
    runs: *comparison
  fig2_8_tenth_q:
    figure: fig2_8
    env: {max_steps: 100, true_process_noise_scale: 0.1}
    runs:
      - {label: "MCTS-DPW", agent: mcts_dpw, max_episodes: 1}
  fig2_8_zero_q:
    figure: fig2_8
    env: {max_steps: 100, true_process_noise_scale: 0.0}
    runs:
      - {label: "MCTS-DPW", agent: mcts_dpw, max_episodes: 1}
  fig2_5:     # the first lap's measurements per true class and the prior they give (the envs are reset afresh)
    figure: fig2_5
    runs:
      - {label: "Random", agent: random, max_episodes: 1}
# `cagefree leaderboard` (schema in cagefree/leaderboard.py): Fig 2.6's classification error at the end.
leaderboard:
  metric: {key: classification_error_final, title: "classification error (final)", better: lower}
  runs:
    - {label: "MCTS-DPW", agent: mcts_dpw}
    - {label: "Greedy", agent: greedy}
    - {label: "Random", agent: random}
  quick: {episodes: 2, max_steps: 5}
  full: {episodes: 30, max_steps: null}
