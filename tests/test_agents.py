"""Agent API: registry, smoke episodes of every planner, SB3 evaluate_policy, SB3Agent."""
import gymnasium as gym
import numpy as np
import pytest

from cagefree import agents
from conftest import PC, smoke_episode

SMALL = {
    "ilqg": {},
    "ileqg": {"theta": 0.5},
    "rat_ilqr": {"num_samples": 6, "num_elite": 2, "cem_iterations": 2},
    "pets": {"cem_iterations": 2, "num_samples": 10, "num_particles": 5, "num_elite": 3},
    "random": {},
}
KEYS = {
    "ilqg": {"compute_time", "iterations", "cost_to_go"},
    "ileqg": {"compute_time", "iterations", "cost_to_go", "theta"},
    "rat_ilqr": {"compute_time", "iterations", "cost_to_go", "theta_star", "theta_max", "breakdowns"},
    "pets": {"compute_time", "best_sampled_cost"},
    "random": set(),
}


@pytest.mark.parametrize("name", sorted(SMALL))
def test_smoke_episode(name, pc_env):
    agent = agents.make(name, pc_env, **SMALL[name])
    assert isinstance(agent, agents.Agent)
    _, last_info = smoke_episode(agent, pc_env)
    assert KEYS[name] <= set(last_info)


def test_registry_errors(pc_env):
    with pytest.raises(ValueError, match="registered agents"):
        agents.make("nope", pc_env)
    with pytest.raises(ValueError, match="allowed keys.*kl_bound"):
        agents.make("rat_ilqr", pc_env, kl_bond=1.0)
    assert agents.agent_defaults("pets", pc_env)["num_particles"] == 50


def test_planner_rejects_bad_observations(pc_env):
    agent = agents.make("ilqg", pc_env)
    with pytest.raises(ValueError, match="shape"):
        agent.act(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        agent.act(np.full(7, np.nan))


def test_rat_ilqr_is_seeded(pc_env):
    def run():
        agent = agents.make("rat_ilqr", pc_env, **SMALL["rat_ilqr"])
        obs, _ = pc_env.reset(seed=3)
        agent.reset(seed=3)
        return [agent.act(obs) for _ in range(2)], agent.last_info["theta_star"]

    (a1, t1), (a2, t2) = run(), run()
    np.testing.assert_array_equal(a1, a2)
    assert t1 == t2


@pytest.mark.parametrize("name", sorted(SMALL))
def test_evaluate_policy_accepts_every_agent(name, pc_env):
    from stable_baselines3.common.evaluation import evaluate_policy

    agent = agents.make(name, pc_env, **SMALL[name])
    mean, std = evaluate_policy(agent, pc_env, n_eval_episodes=2, warn=False)
    assert np.isfinite(mean) and mean <= 0


def test_sb3_training_and_agent(tmp_path):
    from cagefree.evaluation import evaluate
    from cagefree.training import train

    model, path = train(PC, "ppo", 256, seed=0, out=tmp_path, progress=False,
                        env_config={"max_steps": 8})
    assert path.exists()
    env = gym.make(PC, config={"max_steps": 8})
    agent = agents.make("sb3", env, path=str(path))
    rows = evaluate(agent, env, episodes=2, seed=0)
    assert len(rows) == 2 and all(r["length"] == 8 for r in rows)
    with pytest.raises(FileNotFoundError, match="cagefree train"):
        agents.SB3Agent.load(tmp_path / "missing.zip")
