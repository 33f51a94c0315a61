"""The scenario-agnostic core (its import boundary: test_import_boundaries.py): protocols and their errors; validated
configs and settings; the episode guard; pickling; action checks; the belief wrapper's contract."""
import pickle

import gymnasium as gym
import numpy as np
import pytest

from cagefree import agents
from cagefree.actions import check_action
from cagefree.agents.mcts_dpw import action_set
from cagefree.models import pedestrian_crossing as pc
from conftest import PC

BELIEF = "cagefree/RangeOnlyTrackingBelief-v0"
RAW = "cagefree/RangeOnlyTracking-v0"
IDS = sorted(i for i in gym.registry if i.startswith("cagefree/"))


# -- protocols ----------------------------------------------------------------------------------------
def test_agent_that_does_not_fit_the_env_model_says_what_it_needs():
    with pytest.raises(ValueError, match=r"SACBP needs a BeliefModel.*provides TrajectoryModel"):
        agents.make("sacbp", gym.make(PC))
    with pytest.raises(ValueError, match=r"ILEQGAgent needs a TrajectoryModel.*provides BeliefModel"):
        agents.make("ilqg", gym.make(BELIEF))
    with pytest.raises(ValueError, match=r"needs a BeliefTransitionModel.*no `model`"):
        agents.make("mcts_dpw", gym.make("CartPole-v1"))


def test_registering_a_name_twice_raises():
    with pytest.raises(ValueError, match="registered already"):
        agents.register("ilqg", agents.ILEQGAgent)
    agents.register("ilqg", agents.ILEQGAgent, overwrite=True)


def test_rat_ilqr_takes_its_kl_bound_from_the_config_not_the_env():
    env = gym.make(PC, config={"kl": 7.78, "max_steps": 4})
    agent = agents.make("rat_ilqr", env)
    assert agent.kl_bound == 32.02  # configs/pedestrian_crossing.yaml, not the truth's 7.78
    with pytest.raises(ValueError, match="kl_bound"):
        agents.RATiLQR.from_env(env)


# -- validation ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id,config,key", [
    (PC, {"dt": float("inf")}, "dt"), (PC, {"noise_variance": [1e-3, float("nan"), 1, 1, 1, 1]}, "noise_variance"),
    (PC, {"max_steps": 2.5}, "max_steps"), (PC, {"max_steps": float("inf")}, "max_steps"),
    (PC, {"radius": -1}, "radius"), (PC, {"robot_start": [0.0]}, "robot_start"),
    (PC, {"terminate_on_collision": "false"}, "terminate_on_collision"), (PC, {"kl": float("nan")}, "kl"),
    (RAW, {"target_diffusion": -0.1}, "target_diffusion"), (RAW, {"prior_variance": -1.0}, "prior_variance"),
    (RAW, {"robot_start": [1.0]}, "robot_start"), (RAW, {"u_max": 0}, "u_max"),
    (RAW, {"noise": "other"}, "noise"), (RAW, {"num_targets": "20"}, "num_targets"),
])
def test_bad_config_values_raise_naming_key_and_value(env_id, config, key):
    with pytest.raises(ValueError, match=rf"\.{key}(\[\d\])?=.*invalid: expected"):
        gym.make(env_id, config=config)


@pytest.mark.parametrize("name,env_id,settings,key", [
    ("ilqg", PC, {"horizon_steps": 2.7}, "horizon_steps"), ("ileqg", PC, {"theta": float("nan")}, "theta"),
    ("rat_ilqr", PC, {"cem_iterations": 0}, "cem_iterations"), ("rat_ilqr", PC, {"mu_init": -1.0}, "mu_init"),
    ("rat_ilqr", PC, {"sigma_init": 0.0}, "sigma_init"), ("pets", PC, {"smoothing": float("nan")}, "smoothing"),
    ("rat_ilqr", PC, {"use_theta_max": "false"}, "use_theta_max"), ("mcts_dpw", BELIEF, {"depth": -1}, "depth"),
    ("sacbp", BELIEF, {"tcalc": 5.0}, "tcalc"), ("sacbp", BELIEF, {"horizon_s": 2.7}, "horizon_s"),
    ("sacbp", BELIEF, {"num_samples": 0}, "num_samples"),
])
def test_bad_settings_raise_naming_key(name, env_id, settings, key):
    with pytest.raises(ValueError, match=key):
        agents.make(name, gym.make(env_id, config={"max_steps": 4}), **settings)


def test_settings_resolution_includes_yaml_defaults_and_is_validated():
    env = gym.make(PC)
    resolved = agents.resolve_settings("pets", env, {"cem_iterations": 3})
    assert resolved["num_particles"] == 50 and resolved["cem_iterations"] == 3 and "init_std_fraction" in resolved
    assert agents.resolve_settings("pets", env, agent_configs={})["num_particles"] == 50  # dataclass default
    with pytest.raises(ValueError, match="allowed keys"):
        agents.resolve_settings("pets", env, {"num_particle": 3})


def test_theta_draws_are_positive_and_finite():
    import jax

    from cagefree.agents.rat_ilqr import _draw

    for mu, sigma in [(-1e6, 1.0), (-4.0, 1.0), (1.0, 0.0), (0.5, 2.0)]:  # far tail, σ = 0, typical
        draws = np.asarray(_draw(jax.random.key(0), mu, sigma, 10))
        assert draws.shape == (10,) and np.all(draws > 0) and np.all(np.isfinite(draws))


# -- episodes, observations, compatibility ------------------------------------------------------------
def calm_action(space):
    """The zero action of a Box (inside every cagefree box), the first of a Discrete."""
    return np.int64(space.start) if isinstance(space, gym.spaces.Discrete) else np.zeros(space.shape, space.dtype)


@pytest.mark.parametrize("env_id", IDS)
def test_stepping_after_the_episode_ended_raises(env_id):
    env = gym.make(env_id, config={"max_steps": 2})
    env.reset(seed=0)
    for _ in range(2):  # a calm action: random ones may end an episode early (a crash, leaving the road)
        *_, trunc, _ = env.step(calm_action(env.action_space))
    assert trunc
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step(env.action_space.sample())
    env.reset(seed=1)
    env.step(env.action_space.sample())  # usable again


@pytest.mark.parametrize("name", ["sacbp", "greedy", "mcts_dpw", "ergodic"])
def test_belief_agents_reject_bad_observations(name):
    env = gym.make(BELIEF, config={"max_steps": 4})
    agent = agents.make(name, env, **({"n_iterations": 2, "depth": 2} if name == "mcts_dpw" else {}))
    obs, _ = env.reset(seed=0)
    bad = obs.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        agent.act(bad)
    with pytest.raises(ValueError, match="shape"):
        agent.act(obs[:-1])


def test_agent_built_on_another_env_config_is_detected():
    agent = agents.make("ilqg", gym.make(PC, config={"kl": 32.02}))
    agent.check_compatible(gym.make(PC, config={"kl": 32.02}))
    with pytest.raises(ValueError, match="another env config"):
        agent.check_compatible(gym.make(PC, config={"kl": 1.34}))
    with pytest.raises(ValueError, match="observation space"):
        agent.check_compatible(gym.make(PC, config={"max_steps": 9}))


def test_mixture_offset_is_solved_once_per_process():
    pc.solve_mixture_offset.cache_clear()
    for _ in range(4):
        gym.make(PC, config={"kl": 5.5})
    info = pc.solve_mixture_offset.cache_info()
    assert info.misses == 1 and info.hits == 3


# -- pickling -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_every_env_pickles_mid_episode(env_id):
    env = gym.make(env_id, config={"max_steps": 5})
    env.reset(seed=0)
    env.step(calm_action(env.action_space))
    copy = pickle.loads(pickle.dumps(env))
    action = calm_action(env.action_space)
    a, b = env.step(action), copy.step(action)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]


AGENTS = [("ilqg", PC, {}), ("ileqg", PC, {}), ("rat_ilqr", PC, {"num_samples": 4, "num_elite": 2, "cem_iterations": 1}),
          ("pets", PC, {"cem_iterations": 1, "num_particles": 3}), ("random", PC, {}), ("sacbp", BELIEF, {"num_samples": 2}),
          ("greedy", BELIEF, {}), ("mcts_dpw", BELIEF, {"n_iterations": 3, "depth": 2}), ("random", BELIEF, {})]


@pytest.mark.parametrize("name,env_id,settings", AGENTS)
def test_every_agent_pickles_and_acts_the_same(name, env_id, settings):
    env = gym.make(env_id, config={"max_steps": 4})
    agent = agents.make(name, env, **settings)
    obs, _ = env.reset(seed=0)
    agent.reset(seed=0)
    copy = pickle.loads(pickle.dumps(agent))
    np.testing.assert_allclose(agent.act(obs), copy.act(obs), atol=1e-6)


# -- actions and the belief wrapper -------------------------------------------------------------------
def test_discrete_action_checks_and_action_sets():
    space = gym.spaces.Discrete(35)
    assert check_action(3, space) == 3 and check_action(np.int64(34), space) == 34 and check_action(2.0, space) == 2
    for bad in (35, -1, 2.5, np.nan, "a", [1, 2], True):
        with pytest.raises(ValueError, match="integer|in \\["):
            check_action(bad, space)
    assert [int(a) for a in action_set(gym.spaces.Discrete(3, start=1), 5)] == [1, 2, 3]
    grid = action_set(gym.spaces.Box(-1, 1, (2,), np.float32), 3)
    assert len(grid) == 9 and grid[0].dtype == np.float32
    with pytest.raises(ValueError, match="shape"):
        check_action(0.5, gym.spaces.Box(-1, 1, (2,)))


def test_belief_wrapper_takes_its_filter_from_the_registration_and_leaves_the_env_alone():
    spec = gym.spec(BELIEF)
    assert spec.kwargs["filter"] == "cagefree.models.target_tracking:make_filter"
    env = gym.make(BELIEF, config={"max_steps": 5}, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(2))
    assert "belief" not in vars(env.unwrapped)
    with_belief, plain = env.render(), env.unwrapped.render()
    assert with_belief.shape == plain.shape and not np.array_equal(with_belief, plain)  # ellipses drawn
    from cagefree.wrappers import BeliefWrapper

    with pytest.raises(ValueError, match="not found"):
        BeliefWrapper(gym.make(RAW), filter="cagefree.models.target_tracking:nope")


# -- the belief planners on a model that is not ours ---------------------------------------------------
from dataclasses import dataclass  # noqa: E402

import jax.numpy as jnp  # noqa: E402

from cagefree.agents import SACBP, Greedy, MCTSDPW  # noqa: E402
from cagefree.agents.mcts_dpw import DPWSettings  # noqa: E402
from cagefree.agents.sacbp import SACBPSettings  # noqa: E402
from cagefree.filters import GaussianBelief  # noqa: E402


@dataclass(frozen=True)
class LineSearch:
    """A robot at r (1,) on a line looks for a static landmark q ~ N(μ, σ²): y = q − r + v with
    v ~ N(0, 0.01 + 0.1(μ − r)²): measurements are better close by. Belief observation (r, μ, σ², t)."""

    dt: float = 0.2
    dtc: float = 0.05
    action_low = np.array([-5.0], np.float32)
    action_high = np.array([5.0], np.float32)
    control_cost_diag = jnp.array([0.01])
    observation_noise_shape = (1,)

    def split_belief_observation(self, obs):
        obs = np.asarray(obs, np.float32)
        if obs.shape != (4,):
            raise ValueError(f"belief observation must have shape (4,), got {obs.shape}")
        return obs[:1], GaussianBelief(jnp.asarray(obs[1:2]), jnp.asarray(obs[2:3]).reshape(1, 1)), float(obs[3])

    def belief_flow(self, r, belief, u):
        return r + u * self.dtc, belief  # a static landmark: no prediction noise

    def _noise(self, belief, r):
        return 0.01 + 0.1 * (belief.mean[0] - r[0]) ** 2

    def belief_update(self, belief, r, y):
        S = belief.cov[0, 0] + self._noise(belief, r)
        gain = belief.cov[0, 0] / S
        mean = belief.mean + gain * (y - (belief.mean - r))
        return GaussianBelief(mean, (belief.cov * (1 - gain)))

    def sample_observation(self, predicted, r, z):
        return predicted.mean - r + jnp.sqrt(predicted.cov[0, 0] + self._noise(predicted, r)) * z

    def running_cost(self, r, belief, u):
        return 0.5 * jnp.sum(self.control_cost_diag * u**2)

    def terminal_cost(self, belief):
        return belief.cov[0, 0]

    def nominal_policy(self, r, belief):
        return jnp.clip(belief.mean - r, -5.0, 5.0)  # head for the landmark's estimate

    def belief_transition(self, r, belief, u, z):
        r_next = r + u * self.dt
        b_next = self.belief_update(belief, r_next, self.sample_observation(belief, r_next, z))
        return r_next, b_next, -(self.running_cost(r, belief, u) * self.dt + self.terminal_cost(b_next)
                                 - self.terminal_cost(belief))


@pytest.mark.parametrize("make_agent", [
    lambda m, a, o: Greedy(m, a, o),
    lambda m, a, o: SACBP(m, a, o, SACBPSettings(horizon_s=1.0, num_samples=8, epsilon=0.1, tcalc=0.05)),
    lambda m, a, o: MCTSDPW(m, a, o, DPWSettings(depth=3, n_iterations=60, grid_points=3, exploration_constant=0.5)),
], ids=["greedy", "sacbp", "mcts_dpw"])
def test_belief_planners_move_towards_the_informative_place_on_a_user_model(make_agent):
    """With the landmark believed at +5 m, every planner's first action moves the robot towards it."""
    model = LineSearch()
    agent = make_agent(model, gym.spaces.Box(-5.0, 5.0, (1,), np.float32),
                       gym.spaces.Box(-np.inf, np.inf, (4,), np.float32))
    agent.reset(seed=0)
    action = agent.act(np.array([0.0, 5.0, 4.0, 0.0], np.float32))
    assert action.shape == (1,) and action[0] > 0.2, agent.last_info


def test_dpw_uses_a_pluggable_rollout_policy():
    from cagefree.agents.mcts_dpw import dpw_search

    class Chain:
        """Reward 1 for every "right" step: a rollout policy that always goes right values states higher."""
        actions = ["left", "right"]

        def step(self, state, action, rng):
            return state, float(action == "right")

    calls = []

    def right(state, rng):
        calls.append(state)
        return "right"

    settings = DPWSettings(depth=4, n_iterations=20, exploration_constant=0.0, k_state=1.0, alpha_state=0.0)
    index, stats = dpw_search(Chain(), 0, settings, np.random.default_rng(0), rollout_policy=right)
    assert calls and Chain.actions[index] == "right"
    _, with_left = dpw_search(Chain(), 0, settings, np.random.default_rng(0), rollout_policy=lambda s, rng: "left")
    assert stats["best_q"] > with_left["best_q"] + 1  # the rollouts' returns enter the values


def test_an_unhashable_user_model_is_planned_on():
    from oracles import LinearModel

    class Mutable(LinearModel):
        __hash__ = None  # e.g. a plain (non-frozen) dataclass

    base = LinearModel(A=np.eye(1), B=np.eye(1), Q=np.eye(1), R=np.eye(1), Qf=np.eye(1), Wm=0.1 * np.eye(1))
    model = Mutable(**{k: getattr(base, k) for k in ("A", "B", "Q", "R", "Qf", "Wm")})
    agent = agents.ILEQGAgent(model, gym.spaces.Box(-10, 10, (1,), np.float32),
                              gym.spaces.Box(-np.inf, np.inf, (2,), np.float32), agents.ILEQGAgent.Settings(horizon_steps=5))
    agent.reset(seed=0)
    assert agent.act(np.array([1.0, 0.0], np.float32))[0] < 0  # pushes x = 1 back towards 0


def test_belief_wrapper_defaults_to_the_env_filter():
    from cagefree.wrappers import BeliefWrapper

    env = BeliefWrapper(gym.make(RAW, config={"max_steps": 3}))
    obs, info = env.reset(seed=0)
    assert obs.shape == gym.make(BELIEF).observation_space.shape and "worst_entropy" in info
    with pytest.raises(ValueError, match="filter_factory"):
        BeliefWrapper(gym.make(PC))


def test_importing_the_package_sets_no_xla_flags():
    import os
    import subprocess
    import sys

    code = ("import os; os.environ.pop('XLA_FLAGS', None); import cagefree, cagefree.benchmark, cagefree.agents, "
            "cagefree.evaluation; print('XLA_FLAGS' in os.environ)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={k: v for k, v in os.environ.items() if k != "XLA_FLAGS"})
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr


def test_rollout_loop_equals_stepping_the_policy_or_the_given_actions():
    from cagefree.agents.mcts_dpw import rollout_return

    model = LineSearch()
    r, b = jnp.zeros(1), GaussianBelief(jnp.array([5.0]), jnp.array([[4.0]]))
    z = jnp.asarray(np.random.default_rng(0).standard_normal((6, 1)), jnp.float32)
    actions = jnp.asarray(np.random.default_rng(1).uniform(-5, 5, (6, 1)), jnp.float32)
    for given in (None, actions):
        total, r_, b_ = 0.0, r, b
        for k in range(4):  # depth 4 of the 6 draws
            u = model.nominal_policy(r_, b_) if given is None else given[k]
            r_, b_, reward = model.belief_transition(r_, b_, u, z[k])
            total += 0.9**k * float(reward)
        assert float(rollout_return(model, 0.9, r, b, z, 4, given)) == pytest.approx(total, rel=1e-5)
    assert float(rollout_return(model, 0.9, r, b, z, 0, actions)) == 0.0


def test_position_controller_and_model_rollouts_on_a_user_model():
    from cagefree.agents import NominalPolicyAgent

    model = LineSearch()
    spaces_ = (gym.spaces.Box(-5.0, 5.0, (1,), np.float32), gym.spaces.Box(-np.inf, np.inf, (4,), np.float32))
    obs = np.array([0.0, 2.0, 4.0, 0.0], np.float32)
    nominal = NominalPolicyAgent(model, *spaces_)
    assert nominal.act(obs)[0] == pytest.approx(2.0)
    mcts = MCTSDPW(model, *spaces_, DPWSettings(depth=3, n_iterations=30, grid_points=3, rollout="model"))
    mcts.reset(seed=0)
    assert mcts.act(obs)[0] > 0
    with pytest.raises(ValueError, match="nominal_policy"):
        agents.make("position_controller", gym.make(BELIEF))
