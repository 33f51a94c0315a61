"""Agent inputs that used to hang, blow up memory or fail late: bounded settings, belief planners on raw
POMDP envs, settings for agents that take none, and non-finite planner inputs or plans."""
from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
import pytest
from oracles import LinearModel

from cagefree import agents
from cagefree.agents.bic import BIC
from cagefree.agents.exhaustive_search import ExhaustiveSearch, ExhaustiveSearchSettings
from cagefree.agents.greedy import Greedy
from cagefree.agents.mcts_dpw import DPWSettings, MCTSDPW
from cagefree.agents.pets import PETSSettings
from cagefree.agents.rat_ilqr import ILEQGAgent, ILEQGSettings, RATiLQRSettings
from cagefree.agents.rssac import RSSAC, RSSACSettings
from cagefree.agents.sacbp import SACBP, SACBPSettings

CROWD = "cagefree/CrowdNavigation-v0"
BOX1 = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


# -- 1. every count and ratio is bounded ----------------------------------------------------------------
@pytest.mark.parametrize("settings_cls, key, value", [
    (DPWSettings, "n_iterations", 10**9), (DPWSettings, "grid_points", 10**9), (DPWSettings, "depth", 10**6),
    (DPWSettings, "exploration_constant", 1e300), (DPWSettings, "k_action", 1e300), (DPWSettings, "batch_size", 10**9),
    (ILEQGSettings, "horizon_steps", 10**6), (ILEQGSettings, "max_iterations", 10**9), (ILEQGSettings, "theta", 1e300),
    (ILEQGSettings, "eps_min", 1e-300), (ILEQGSettings, "delta0", 1e300),
    (RATiLQRSettings, "num_samples", 10**6), (RATiLQRSettings, "cem_iterations", 10**6),
    (RATiLQRSettings, "max_redraws", 10**6), (RATiLQRSettings, "kl_bound", 1e300),
    (RATiLQRSettings, "sigma_init", 1e300),
    (PETSSettings, "horizon_steps", 10**6), (PETSSettings, "num_particles", 10**9), (PETSSettings, "cem_iterations", 10**6),
    (SACBPSettings, "num_samples", 10**9), (SACBPSettings, "horizon_s", 1e300),
    (RSSACSettings, "num_samples", 10**9), (RSSACSettings, "directions", 10**9), (RSSACSettings, "theta", 1e300),
    (ExhaustiveSearchSettings, "num_samples", 10**9), (ExhaustiveSearchSettings, "amplitude", 1e300),
    (agents.BIC.Settings, "lq_steps", 10**9), (agents.Greedy.Settings, "samples_per_action", 10**9),
    (agents.Greedy.Settings, "speed", 1e300),
])
def test_huge_settings_raise_naming_the_limit(settings_cls, key, value):
    with pytest.raises(ValueError, match=rf"{key}=.*expected.*[<>]= "):
        settings_cls(**{key: value})


@pytest.mark.parametrize("settings", [dict(num_samples=10_000, num_particles=10_000)])
def test_sampling_planner_products_are_bounded(settings):
    with pytest.raises(ValueError, match=r"num_samples · num_particles · horizon_steps <="):
        PETSSettings(**settings)
    with pytest.raises(ValueError, match=r"num_samples · horizon_steps <= 100000"):
        RATiLQRSettings(kl_bound=1.0, num_samples=1000, horizon_steps=1000)


def test_settings_lists_and_sequence_counts_are_bounded():
    with pytest.raises(ValueError, match="epsilons must hold 1 to 64"):
        RSSACSettings(epsilons=tuple(0.001 * i for i in range(100)))
    with pytest.raises(ValueError, match="amplitudes must hold at most 16"):
        RSSACSettings(amplitudes=(1.0,) * 17)
    with pytest.raises(ValueError, match=r"\(directions \+ 1\)\^depth · num_samples <="):
        ExhaustiveSearchSettings(depth=6, directions=8, num_samples=100)


@dataclass(frozen=True)
class Chain:
    """A BeliefModel on a line (what the belief planners need, nothing more): r (1,), belief = (mean,),
    belief observation (r, mean, t)."""

    dt: float = 0.1
    dtc: float = 0.01
    action_low = np.array([-1.0], np.float32)
    action_high = np.array([1.0], np.float32)
    control_cost_diag = jnp.array([1.0])
    observation_noise_shape = (1,)

    def split_belief_observation(self, obs):
        obs = np.asarray(obs, np.float32)
        if obs.shape != (3,):
            raise ValueError(f"belief observation must have shape (3,), got {obs.shape}")
        return obs[:1], (jnp.asarray(obs[1:2]),), float(obs[2])

    def belief_flow(self, r, belief, u):
        return r + u * self.dtc, belief

    def belief_update(self, belief, r, y):
        return (belief[0] + 0.5 * y,)

    def sample_observation(self, predicted, r, z):
        return z

    def running_cost(self, r, belief, u):
        return 0.5 * jnp.sum(u ** 2)

    def terminal_cost(self, belief):
        return jnp.sum(belief[0] ** 2)

    def belief_transition(self, r, belief, u, z):
        return r + u * self.dt, (belief[0] + 0.5 * z,), -jnp.sum(u ** 2)


BELIEF_OBS = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)


def test_env_dependent_products_are_bounded_at_construction():
    """Action-set size (grid_points ** action dims), tree entries, horizon / dtc cells and draws per step."""
    box3 = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    with pytest.raises(ValueError, match=r"at most 10000 actions, got 1000000 \(grid_points 100 \*\* 3"):
        MCTSDPW(Chain(), box3, BELIEF_OBS, DPWSettings(grid_points=100))
    with pytest.raises(ValueError, match=r"n_iterations · actions <="):
        MCTSDPW(Chain(), gym.spaces.Discrete(5000), BELIEF_OBS, DPWSettings(n_iterations=100_000))
    with pytest.raises(ValueError, match=r"horizon_s / dtc <= 100000 cells"):
        SACBP(Chain(dtc=1e-5, dt=0.1), BOX1, BELIEF_OBS, SACBPSettings(horizon_s=10.0, epsilon=0.01))
    with pytest.raises(ValueError, match=r"num_samples · horizon_s / dtc <="):
        SACBP(Chain(), BOX1, BELIEF_OBS, SACBPSettings(horizon_s=100.0, num_samples=10_000, epsilon=0.01))
    with pytest.raises(ValueError, match="a positive multiple of dt"):  # 0 cells used to be accepted
        SACBP(Chain(), BOX1, BELIEF_OBS, SACBPSettings(horizon_s=0.001, epsilon=0.001, tcalc=0.0))
    with pytest.raises(ValueError, match=r"actions · samples_per_action <="):
        Greedy(Chain(), gym.spaces.Discrete(10_000), BELIEF_OBS, Greedy.Settings(samples_per_action=1000))


def test_crowd_planner_cells_are_bounded():
    env = gym.make(CROWD)
    with pytest.raises(ValueError, match="replan_interval a positive multiple of the env step"):
        agents.make("exhaustive_search", env, replan_interval=1e-9)  # 0 cells used to be accepted
    with pytest.raises(ValueError, match=r"horizon_s / dtc <= 10000 cells"):
        agents.make("rssac", env, horizon_s=900.0, tcalc=0.0)
    with pytest.raises(ValueError, match=r"num_samples · horizon_s / dtc <="):
        agents.make("rssac", env, horizon_s=100.0, num_samples=10_000)


def test_defaults_and_scenario_settings_stay_valid():
    for settings_cls in (DPWSettings, ILEQGSettings, PETSSettings, SACBPSettings, RSSACSettings,
                         ExhaustiveSearchSettings, BIC.Settings, Greedy.Settings):
        settings_cls()
    RATiLQRSettings(kl_bound=32.02)


# -- 2. belief planners on the raw POMDP env ---------------------------------------------------------------
@pytest.mark.parametrize("name, env_id, belief_id", [
    ("sacbp", "cagefree/RangeOnlyTracking-v0", "cagefree/RangeOnlyTrackingBelief-v0"),
    ("greedy", "cagefree/MotionCommunication-v0", "cagefree/MotionCommunicationBelief-v0"),
    ("mcts_dpw", "cagefree/MotionCommunication-v0", "cagefree/MotionCommunicationBelief-v0"),
    ("position_controller", "cagefree/ObjectManipulation-v0", "cagefree/ObjectManipulationBelief-v0"),
])
def test_belief_planners_reject_the_raw_pomdp_at_make(name, env_id, belief_id):
    with pytest.raises(ValueError, match=rf"plans on a belief env.*gym.make\('{belief_id}'\)"):
        agents.make(name, gym.make(env_id))


def test_belief_planners_reject_a_non_belief_observation_space_when_built_directly():
    with pytest.raises(ValueError, match=r"plans on a belief env.*shape \(3,\), got \(5,\)"):
        Greedy(Chain(), BOX1, gym.spaces.Box(-np.inf, np.inf, (5,), np.float32))
    Greedy(Chain(), BOX1, BELIEF_OBS)  # the belief observation is accepted


# -- 3. settings for agents that take none -------------------------------------------------------------------
def test_settings_for_an_agent_without_settings_raise_at_resolution():
    env = gym.make("cagefree/PedestrianCrossing-v0")
    with pytest.raises(ValueError, match=r"'random' takes no settings.*\['x'\]"):
        agents.resolve_settings("random", env, {"x": 3})
    with pytest.raises(ValueError, match=r"'random' takes no settings"):
        agents.make("random", env, x=3)
    assert agents.resolve_settings("random", env) == {}


def test_a_factory_functions_settings_are_its_keyword_parameters():
    env = gym.make("cagefree/PedestrianCrossing-v0")

    def factory(env, gain: float, seed: int = 0):
        return agents.RandomAgent(None, env.action_space, env.observation_space)

    agents.register("_test_factory", factory, overwrite=True)
    try:
        assert agents.resolve_settings("_test_factory", env, {"gain": 1.0}) == {"gain": 1.0}
        with pytest.raises(ValueError, match=r"unknown _test_factory setting key\(s\) \['x'\]"):
            agents.resolve_settings("_test_factory", env, {"gain": 1.0, "x": 3})
        with pytest.raises(ValueError, match=r"needs the setting\(s\) \['gain'\]"):
            agents.resolve_settings("_test_factory", env, {})
    finally:
        del agents.REGISTRY["_test_factory"]
    with pytest.raises(ValueError, match="expected an Agent class with from_env or a factory"):
        agents.register("_test_bad", 3)


# -- 4. non-finite planner inputs raise, numerical failures are reported -----------------------------------
def _crowd_step():
    env = gym.make(CROWD)
    obs, info = env.reset(seed=0)
    for _ in range(3):  # let pedestrians appear
        if len(info["pedestrians"].history):
            break
        obs, _, _, _, info = env.step(np.zeros(2, np.float32))
    assert len(info["pedestrians"].history), "no pedestrian in the first steps"
    return env, obs, info


def _nan_history(info):
    peds = info["pedestrians"]
    history = np.array(peds.history, np.float32)
    history[0, -1] = np.nan
    return {**info, "pedestrians": peds._replace(history=history)}


def _nan_goal(info):
    return {**info, "reference": {**info["reference"], "goal": np.array([np.nan, 0.0])}}


@pytest.mark.parametrize("corrupt, field", [
    (_nan_history, r"\['context'\]\.histories must be finite.*info\['pedestrians'\]\.history"),
    (_nan_goal, r"\['context'\]\.reference must be finite.*info\['reference'\]\['goal'\]"),
])
@pytest.mark.parametrize("name", ["rssac", "nominal_search", "exhaustive_search"])
def test_crowd_planners_reject_non_finite_inputs_before_planning(name, corrupt, field):
    env, obs, info = _crowd_step()
    agent = agents.make(name, env, num_samples=2)
    agent.reset(seed=0)
    with pytest.raises(ValueError, match=field):
        agent.act(obs, corrupt(info))


def test_bic_rejects_a_non_finite_reference():
    env, obs, info = _crowd_step()
    agent = agents.make("bic", env)
    with pytest.raises(ValueError, match=r"cell_inputs \['reference'\] must be finite.*info\['reference'\]\['goal'\]"):
        agent.act(obs, _nan_goal(info))
    agent.act(obs, info)
    assert agent.last_info["failed"] is False


@dataclass(frozen=True)
class NaNCostWorld:
    """A SampledCostModel whose sampled costs are NaN: a numerical failure inside the planner."""

    dt: float = 0.1
    dtc: float = 0.1
    dto: float = 0.1
    action_dim: int = 2
    control_cost_diag = jnp.ones(2)

    def plan_inputs(self, observation, info):
        return np.asarray(observation[:2], np.float32), 0.0, np.zeros(1, np.float32)

    def project_control(self, u):
        return jnp.clip(u, -1.0, 1.0)

    def sample_world(self, key, context, num_samples):
        return jnp.zeros((num_samples, 1))

    def sample_costs(self, x, t, U, context, samples):
        return jnp.full(samples.shape[0], jnp.nan) + jnp.sum(U) + jnp.sum(x)


OBS2 = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
BOX2 = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)


@pytest.mark.parametrize("make_agent", [
    lambda: RSSAC(NaNCostWorld(), BOX2, OBS2, RSSACSettings(horizon_s=0.3, num_samples=2, tcalc=0.0, epsilons=(0.0, 0.1),
                                                            amplitudes=(1.0,), directions=1)),
    lambda: ExhaustiveSearch(NaNCostWorld(), BOX2, OBS2, ExhaustiveSearchSettings(depth=1, directions=1,
                                                                                  num_samples=2)),
], ids=["rssac", "exhaustive_search"])
def test_a_non_finite_risk_is_a_reported_failure_with_a_finite_action(make_agent):
    agent = make_agent()
    agent.reset(seed=0)
    action = agent.act(np.zeros(2, np.float32), {})
    info = agent.last_info
    assert np.all(np.isfinite(action)) and info["failed"] is True and "risk" in info["failure"]
    assert all(np.isfinite(v) for v in info.values() if isinstance(v, float)), info  # no nan reported


def test_mpc_reports_a_non_finite_cost_to_go_as_failed():
    class NaNCost(LinearModel):
        def cost(self, x, u, t):
            return jnp.nan * jnp.sum(x)

    model = NaNCost(A=np.eye(1), B=np.eye(1), Q=np.eye(1), R=np.eye(1), Qf=np.eye(1), Wm=0.1 * np.eye(1))
    agent = ILEQGAgent(model, gym.spaces.Box(-10, 10, (1,), np.float32), gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
                       ILEQGSettings(horizon_steps=3, max_iterations=1))
    agent.reset(seed=0)
    action = agent.act(np.array([1.0, 0.0], np.float32))
    info = agent.last_info
    assert np.all(np.isfinite(action)) and info["failed"] is True and "cost_to_go" in info["failure"]
    np.testing.assert_array_equal(action, np.zeros(1))  # the (zero) warm start, not the solver's plan


def test_the_registry_imports_planners_lazily_and_names_bad_entry_points():
    import subprocess
    import sys

    code = ("import sys, cagefree.agents as a; print(sorted(m for m in sys.modules if m.startswith('cagefree.agents.')));"
            "a.factory_of('rssac'); print('cagefree.agents.rssac' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "['cagefree.agents.base']" and out[1] == "True"
    agents.register("_test_lazy", "cagefree.agents.nowhere:Planner")
    try:
        with pytest.raises(ValueError, match="does not import"):
            agents.factory_of("_test_lazy")
        with pytest.raises(ValueError, match="module:attribute"):
            agents.register("_test_bad", "no_colon")
    finally:
        del agents.REGISTRY["_test_lazy"]
    assert agents.factory_of("nominal_policy") is agents.factory_of("position_controller")
