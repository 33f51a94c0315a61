# Pedestrian crossing (thesis chapter 5). Spec: shared/spec/pedestrian_crossing.md.
# env: keys of cagefree.models.pedestrian_crossing.PedestrianCrossingParams (its defaults are the spec's).
# agents: settings per registry name (cagefree.agents.make); defaults = thesis / RATiLQR.jl values.
env_id: cagefree/PedestrianCrossing-v0
reports: cagefree.reports.pedestrian_crossing   # FIGURES: the experiments' `figure:`
env: {}
agents:
  ilqg: {theta: 0.0, horizon_steps: 20}
  ileqg: {theta: 1.0, horizon_steps: 20}
  rat_ilqr: {kl_bound: 32.02, horizon_steps: 20, num_samples: 10, num_elite: 3, cem_iterations: 5, mu_init: 1.0,
             sigma_init: 2.0}  # d: the KL bound the planner is robust to (never read from the env)
  pets: {horizon_steps: 20, cem_iterations: 5, num_samples: 25, num_particles: 50, num_elite: 5, smoothing: 0.1}

# Experiments of scripts/benchmark.py (seeds 0..episodes-1), schema in cagefree/benchmark.py. A run is
# {label, agent, settings, env, env_id}; runs with the same agent, resolved settings, env id and resolved env
# params are computed once and shared between experiments.
experiments:
  table5_1:   # Table 5.1 / Fig 5.3: min separation under the kl = 32.02 truth
    figure: table5_1
    env: {kl: 32.02}
    runs:
      - {label: "RAT iLQR", agent: rat_ilqr, settings: {kl_bound: 32.02}}
      - {label: "iLQG", agent: ilqg}
      - {label: "PETS", agent: pets}
  fig5_4:     # theta*/theta_max against the KL bound d (truth kl = d)
    figure: fig5_4
    runs:
      - {label: "RAT iLQR d=1.34", agent: rat_ilqr, settings: {kl_bound: 1.34}, env: {kl: 1.34}}
      - {label: "RAT iLQR d=7.78", agent: rat_ilqr, settings: {kl_bound: 7.78}, env: {kl: 7.78}}
      - {label: "RAT iLQR d=32.02", agent: rat_ilqr, settings: {kl_bound: 32.02}, env: {kl: 32.02}}
  table5_2:   # RAT iLQR vs iLEQG with theta_max: collisions and tracking error
    runs:
      - {label: "RAT iLQR d=1.34", agent: rat_ilqr, settings: {kl_bound: 1.34}, env: {kl: 1.34}}
      - {label: "iLEQG theta_max d=1.34", agent: rat_ilqr, settings: {kl_bound: 1.34, use_theta_max: true}, env: {kl: 1.34}}
      - {label: "RAT iLQR d=7.78", agent: rat_ilqr, settings: {kl_bound: 7.78}, env: {kl: 7.78}}
      - {label: "iLEQG theta_max d=7.78", agent: rat_ilqr, settings: {kl_bound: 7.78, use_theta_max: true}, env: {kl: 7.78}}
      - {label: "RAT iLQR d=32.02", agent: rat_ilqr, settings: {kl_bound: 32.02}, env: {kl: 32.02}}
      - {label: "iLEQG theta_max d=32.02", agent: rat_ilqr, settings: {kl_bound: 32.02, use_theta_max: true}, env: {kl: 32.02}}
  fig5_5:     # min separation vs tracking error at d = 32.02
    figure: fig5_5
    env: {kl: 32.02}
    runs:
      - {label: "iLQG", agent: ilqg}
      - {label: "RAT iLQR", agent: rat_ilqr, settings: {kl_bound: 32.02}}
      - {label: "iLEQG theta_max", agent: rat_ilqr, settings: {kl_bound: 32.02, use_theta_max: true}}
  fig5_2:     # one episode, same seed: RAT iLQR with d = 0 (= iLQG) and d = 32.02, planned trajectories
    figure: fig5_2
    record_trajectories: true
    trajectory_seed: 0
    env: {kl: 32.02}
    runs:
      - {label: "RAT iLQR d=0", agent: rat_ilqr, settings: {kl_bound: 0.0}}
      - {label: "RAT iLQR d=32.02", agent: rat_ilqr, settings: {kl_bound: 32.02}}
# Columns of every summary table: {key: episode row key, title, format: mean_std | count | median, digits}
summary_columns:
  - {key: collision, title: collisions, format: count}
  - {key: min_separation, title: "min separation (m)", format: mean_std}
  - {key: tracking_error, title: "tracking error (m)", format: mean_std}
  - {key: return, title: return, format: mean_std, digits: 1}
  - {key: step_time_median, title: "step time median (s)", format: median}
  - {key: step_time_p95, title: "step time p95 (s)", format: median}
  - {key: theta_ratio_mean, title: "θ*/θ_max", format: mean_std}
# `cagefree leaderboard` (schema in cagefree/leaderboard.py): Table 5.1's setting, min separation under the
# kl = 32.02 truth; the Table 5.1 planners.
leaderboard:
  env: {kl: 32.02}
  metric: {key: min_separation, title: "min separation (m)", better: higher}
  also:
    - {key: collision, title: "collision rate", digits: 2}
    - {key: tracking_error, title: "tracking error (m)", digits: 2}
  runs:
    - {label: "RAT iLQR", agent: rat_ilqr, settings: {kl_bound: 32.02}}
    - {label: "iLQG", agent: ilqg}
    - {label: "PETS", agent: pets}
    - {label: "Random", agent: random}
  quick: {episodes: 3, max_steps: 40}
  full: {episodes: 30, max_steps: null}
