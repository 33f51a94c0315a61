# cagefree's trajectory planners on highway-env (README: "Use a cagefree planner on your own env").
# env: highway-env's keys pass through, the adapter's are the fields of cagefree.models.highway.HighwayParams.
# One env step = 1 s (policy_frequency 1), so horizon 8 = 8 s. The SB3 PPO baseline of highway_fast is
# trained with highway-env's own recipe (configs/sb3/ppo.yml) and added with --sb3. The highway_idm row is
# highway-env's own IDM/MOBIL driver on the ego (cagefree.envs.highway.HighwayEnvDriver): it reads the simulator
# and acts every simulation frame (policy_frequency = simulation_frequency), a reference, not a planner.
env_id: cagefree/HighwayIntersection-v0
reports: cagefree.reports.highway
env: {}
agents:
  # line search on the candidate's expected cost: the reference code's cost-to-go test (its cost plus the next
  # step's predicted improvement) rejected every step once the plan had left the road, and iLQG kept a plan
  # driving off it (2.9e6 cost where braking from the same state cost 4.6e5)
  ilqg: {theta: 0.0, horizon_steps: 8, max_iterations: 50, line_search_value: expected_cost}
  # RAT iLQR: θ_max ≈ 0.01 here (W⁻¹ − θS stops being PD), and risk sensitivity costs crashes on these seeds: a fixed
  # θ = 0.002 crashed in 5/30 screening episodes where θ = 0 and θ = 1e-5 crashed in none; d = 0.01 gave θ* ≈ 0.002
  # (7/60). s0(θ) + d/θ is least near θ = 2e-4 on the traced states; RATiLQR.jl's doubling of the first θ
  # distribution (adapt_cem_init) lifted the search's start to ~0.016 ± 0.032, where it collapsed at θ ≈ 0.0015:
  # 11/120 screening crashes with it, 5/120 restarting every step from 0.0005 ± 0.001
  rat_ilqr: {kl_bound: 0.0001, horizon_steps: 8, max_iterations: 50, num_samples: 10, num_elite: 3, cem_iterations: 5,
             mu_init: 0.0005, sigma_init: 0.001, adapt_cem_init: false, line_search_value: expected_cost,
             sample_max_evaluations: 1}   # each θ sample scored by the backward pass at the warm start (all share
             # its one linearisation); the final solve at θ* runs to convergence. 8: ~1.5 s per step
  pets: {horizon_steps: 8, cem_iterations: 5, num_samples: 25, num_particles: 20, num_elite: 5, smoothing: 0.1}
summary_columns:
  - {key: crashed, title: "crashes", format: count}
  - {key: is_success, title: "successes (arrived / not crashed)", format: count}
  - {key: mean_speed, title: "mean speed (m/s)", format: mean_std}
  - {key: return, title: "highway-env return", format: mean_std, digits: 2}
  - {key: cost, title: "our cost (sum)", format: mean_std, digits: 1}   # Σ info["stage_cost"] (info["cost"] is the crash indicator)
  - {key: step_time_median, title: "step time median (s)", format: median}
  - {key: step_time_p95, title: "step time p95 (s)", format: median}
experiments:
  intersection:
    figure: episode_paths
    record_trajectories: true
    trajectory_seed: 0
    runs:
      - {label: "iLQG", agent: ilqg}
      - {label: "RAT iLQR", agent: rat_ilqr}
      - {label: "PETS", agent: pets}
      - {label: "Random", agent: random}
      - {label: "highway-env IDM (reads the simulator)", agent: highway_idm, env: {policy_frequency: 15}}
  highway_fast:
    env_id: cagefree/HighwayFast-v0
    runs:
      - {label: "iLQG", agent: ilqg}
      - {label: "RAT iLQR", agent: rat_ilqr}
      - {label: "PETS", agent: pets}
      - {label: "Random", agent: random}
      - {label: "highway-env IDM (reads the simulator)", agent: highway_idm, env: {policy_frequency: 5}}
# `cagefree leaderboard` (schema in cagefree/leaderboard.py): crashes on highway_fast, the experiment of the
# SB3 PPO baseline (trained on HighwayFast-v0); the crash rate = crashes / episodes.
leaderboard:
  env_id: cagefree/HighwayFast-v0
  metric: {key: crashed, title: "crash rate", better: lower, digits: 2}
  also:
    - {key: mean_speed, title: "mean speed (m/s)", digits: 1}
  runs:
    - {label: "iLQG", agent: ilqg}
    - {label: "RAT iLQR", agent: rat_ilqr}
    - {label: "PETS", agent: pets}
    - {label: "Random", agent: random}
  quick: {episodes: 2, max_steps: 10}
  full: {episodes: 50, max_steps: null}
