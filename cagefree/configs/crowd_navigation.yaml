# Crowd navigation with RSSAC (thesis chapter 4). Spec: shared/spec/crowd_navigation.md.
# env: keys of cagefree.models.crowd_navigation.CrowdNavigationParams. The ETH/HOTEL/UNIV runs replay the
# ETH/UCY files under data_dir (the Trajectron++ raw/ layout; relative to this file, or $CAGEFREE_DATA;
# override with --env data_dir=PATH).
# agents: the authors' settings (reference_code_facts.md §4.4-4.9).
env_id: cagefree/CrowdNavigation-v0
env: {data_dir: !path "${CAGEFREE_DATA:-../../../shared/data/eth_ucy}"}
agents:
  rssac: {horizon_s: 4.8, num_samples: 30, theta: 0.0, tcalc: 0.1, amplitudes: [2.0, 4.0], directions: 8,
          epsilons: [0.0, 0.001, 0.002, 0.004, 0.008, 0.016, 0.02, 0.04, 0.08]}
  nominal_search: {horizon_s: 4.8, num_samples: 30, theta: 0.0, tcalc: 0.1, amplitudes: [2.0, 4.0], directions: 8}
  exhaustive_search: {depth: 4, amplitude: 3.0, directions: 8, num_samples: 30, theta: 0.0}
  bic: {min_distance: 0.8, lq_steps: 12}
reports: cagefree.reports.crowd_navigation   # FIGURES: the experiments' `figure:`
summary_columns:
  - {key: min_distance, title: "min distance (m)", format: mean_std}
  - {key: normalized_goal_distance, title: "normalised goal distance", format: mean_std}
  - {key: collision, title: "collisions (< 0.4 m)", format: count}
  - {key: is_success, title: "successes", format: count}
  - {key: intrusion, title: "time within 0.8 m", format: mean_std}
  - {key: path_length, title: "path length (m)", format: mean_std}
  - {key: step_time_median, title: "step time median (s)", format: median}
  - {key: step_time_p95, title: "step time p95 (s)", format: median}
experiments:
  fig4_2:     # min distance vs normalised goal distance (mean ± std) per scene; exhaustive search
              # (~0.5 s per replan, not real time) stops at 30 episodes
    figure: fig4_2
    runs:
      - {label: "RSSAC / ETH", agent: rssac, env: {scene: eth}}
      - {label: "Nominal search / ETH", agent: nominal_search, env: {scene: eth}}
      - {label: "Exhaustive search / ETH", agent: exhaustive_search, env: {scene: eth}, max_episodes: 30}
      - {label: "BIC / ETH", agent: bic, env: {scene: eth}}
      - {label: "RSSAC / HOTEL", agent: rssac, env: {scene: hotel}}
      - {label: "Nominal search / HOTEL", agent: nominal_search, env: {scene: hotel}}
      - {label: "Exhaustive search / HOTEL", agent: exhaustive_search, env: {scene: hotel}, max_episodes: 30}
      - {label: "BIC / HOTEL", agent: bic, env: {scene: hotel}}
      - {label: "RSSAC / UNIV", agent: rssac, env: {scene: univ}}
      - {label: "Nominal search / UNIV", agent: nominal_search, env: {scene: univ}}
      - {label: "BIC / UNIV", agent: bic, env: {scene: univ}}
      - {label: "RSSAC / synthetic", agent: rssac, env: {scene: synthetic}}
      - {label: "Nominal search / synthetic", agent: nominal_search, env: {scene: synthetic}}
      - {label: "Exhaustive search / synthetic", agent: exhaustive_search, env: {scene: synthetic}, max_episodes: 30}
      - {label: "BIC / synthetic", agent: bic, env: {scene: synthetic}}
  fig4_2_learned:  # RSSAC (θ = 0 and 1: Figs 4.2 and 4.3) with each scene's held-out learned predictor beside CV
    figure: fig4_2
    runs:
      - {label: "RSSAC CV / ETH", agent: rssac, env: {scene: eth}}
      - {label: "RSSAC learned / ETH", agent: rssac, env: {scene: eth, predictor: learned}}
      - {label: "RSSAC CV / HOTEL", agent: rssac, env: {scene: hotel}}
      - {label: "RSSAC learned / HOTEL", agent: rssac, env: {scene: hotel, predictor: learned}}
      - {label: "RSSAC CV / UNIV", agent: rssac, env: {scene: univ}}
      - {label: "RSSAC learned / UNIV", agent: rssac, env: {scene: univ, predictor: learned}}
      - {label: "RSSAC θ=1 CV / UNIV", agent: rssac, settings: {theta: 1.0}, env: {scene: univ}}
      - {label: "RSSAC θ=1 learned / UNIV", agent: rssac, settings: {theta: 1.0}, env: {scene: univ, predictor: learned}}
      - {label: "RSSAC CV / synthetic", agent: rssac, env: {scene: synthetic}}
      - {label: "RSSAC learned / synthetic", agent: rssac, env: {scene: synthetic, predictor: learned}}
      - {label: "RSSAC θ=1 CV / ETH", agent: rssac, settings: {theta: 1.0}, env: {scene: eth}}
      - {label: "RSSAC θ=1 learned / ETH", agent: rssac, settings: {theta: 1.0}, env: {scene: eth, predictor: learned}}
      - {label: "RSSAC θ=1 CV / HOTEL", agent: rssac, settings: {theta: 1.0}, env: {scene: hotel}}
      - {label: "RSSAC θ=1 learned / HOTEL", agent: rssac, settings: {theta: 1.0}, env: {scene: hotel, predictor: learned}}
      - {label: "RSSAC θ=1 CV / synthetic", agent: rssac, settings: {theta: 1.0}, env: {scene: synthetic}}
      - {label: "RSSAC θ=1 learned / synthetic", agent: rssac, settings: {theta: 1.0}, env: {scene: synthetic, predictor: learned}}
  fig4_3:     # RSSAC θ = 0 vs θ = 1: the spread of the min distance
    figure: fig4_3
    runs:
      - {label: "RSSAC θ=0 / ETH", agent: rssac, env: {scene: eth}}
      - {label: "RSSAC θ=1 / ETH", agent: rssac, settings: {theta: 1.0}, env: {scene: eth}}
      - {label: "RSSAC θ=0 / HOTEL", agent: rssac, env: {scene: hotel}}
      - {label: "RSSAC θ=1 / HOTEL", agent: rssac, settings: {theta: 1.0}, env: {scene: hotel}}
      - {label: "RSSAC θ=0 / UNIV", agent: rssac, env: {scene: univ}}
      - {label: "RSSAC θ=1 / UNIV", agent: rssac, settings: {theta: 1.0}, env: {scene: univ}}
      - {label: "RSSAC θ=0 / synthetic", agent: rssac, env: {scene: synthetic}}
      - {label: "RSSAC θ=1 / synthetic", agent: rssac, settings: {theta: 1.0}, env: {scene: synthetic}}
  fig4_6:     # the intersection: risk sensitivity vs cost tuning (min distance, probability of yielding)
    figure: fig4_6
    env_id: cagefree/CrowdIntersection-v0
    env: {data_dir: null}
    columns:
      - {key: yielded, title: "yielded", format: count}
    runs:
      - {label: "θ=0", agent: rssac}
      - {label: "θ=0.5", agent: rssac, settings: {theta: 0.5}}
      - {label: "θ=1", agent: rssac, settings: {theta: 1.0}}
      - {label: "α=150", agent: rssac, env: {collision_weight: 150.0}}
      - {label: "α=200", agent: rssac, env: {collision_weight: 200.0}}
      - {label: "λ=0.25", agent: rssac, env: {collision_scale: 0.25}}
      - {label: "λ=0.3", agent: rssac, env: {collision_scale: 0.3}}
  fig4_6_coupled:  # fig4_6 with the authors' truth: each pedestrian position drawn from RSSAC's own 30 samples
    figure: fig4_6
    env_id: cagefree/CrowdIntersection-v0
    env: {data_dir: null, pedestrian_truth: planner_samples}
    columns:
      - {key: yielded, title: "yielded", format: count}
      - {key: truth_from_planner, title: "coupled draws", format: mean_std}
    runs:
      - {label: "θ=0", agent: rssac}
      - {label: "θ=0.5", agent: rssac, settings: {theta: 0.5}}
      - {label: "θ=1", agent: rssac, settings: {theta: 1.0}}
      - {label: "α=150", agent: rssac, env: {collision_weight: 150.0}}
      - {label: "α=200", agent: rssac, env: {collision_weight: 200.0}}
      - {label: "λ=0.25", agent: rssac, env: {collision_scale: 0.25}}
      - {label: "λ=0.3", agent: rssac, env: {collision_scale: 0.3}}
  fig4_4:     # one HOTEL run, θ = 0 and θ = 1 on the same seed, with the sampled predictions
    figure: fig4_4
    record_trajectories: true
    trajectory_seed: 0
    env: {scene: hotel}
    runs:
      - {label: "RSSAC θ=0", agent: rssac}
      - {label: "RSSAC θ=1", agent: rssac, settings: {theta: 1.0}}
# `cagefree leaderboard` (schema in cagefree/leaderboard.py): Fig 4.2's min distance (its safety axis) on the
# synthetic crowd (no data files needed; the scene the shipped PPO baseline trains on); the Fig 4.2 planners.
leaderboard:
  env: {scene: synthetic}
  metric: {key: min_distance, title: "min distance (m)", better: higher}
  also:   # CrowdNav's metrics beside the thesis'
    - {key: normalized_goal_distance, title: "goal distance (normalised)"}
    - {key: collision, title: "collision rate", digits: 2}
    - {key: success, title: "success rate", digits: 2}
    - {key: time_to_goal, title: "time to goal (s)", digits: 1}
    - {key: discomfort, title: "discomfort frequency", digits: 3}
  runs:
    - {label: "RSSAC", agent: rssac}
    - {label: "Nominal search", agent: nominal_search}
    - {label: "Exhaustive search", agent: exhaustive_search, max_episodes: 30}
    - {label: "BIC", agent: bic}
    - {label: "Random", agent: random}
  quick: {episodes: 2, max_steps: 50}
  full: {episodes: 100, max_steps: null}
