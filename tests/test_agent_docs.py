"""The agent documentation is made from the code (cagefree.agents.reference), and the agent template's
contract (BaseAgent.act: timing, the non-finite fallback, one key recipe; renamed settings)."""
from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from cagefree.agents import BaseAgent, reference
from cagefree.agents.pets import PETSSettings
from cagefree.agents.rssac import RSSACSettings
from cagefree.config import merge_config

ROOT = Path(__file__).resolve().parents[1]


def test_every_setting_of_every_registered_agent_is_documented():
    assert reference.undocumented() == []


@pytest.mark.parametrize("where, make", [(reference.TABLE, reference.readme_table),
                                         (reference.REFERENCE, reference.settings_reference)])
def test_generated_agent_docs_match_the_code(where, make):
    file, marker = where
    found = reference.block(ROOT / file, marker)
    assert found is not None, f"{file} lost its {marker} markers"
    assert found.rstrip("\n") == make().rstrip("\n"), \
        f"{file} drifted from the code: run python -m cagefree.agents.reference --write"


def test_the_reference_names_unit_and_thesis_value():
    text = reference.settings_reference()
    assert "| `horizon_steps` | 20 | env steps |" in text and "| `horizon_s` | 4.8 | s |" in text
    assert "pedestrian_crossing: 32.02" in text  # the scenario configs' thesis values


@pytest.mark.parametrize("settings, old, new", [(PETSSettings, "iterations", "cem_iterations"),
                                                (PETSSettings, "num_sequences", "num_samples"),
                                                (PETSSettings, "horizon", "horizon_steps"),
                                                (RSSACSettings, "horizon", "horizon_s")])
def test_renamed_settings_name_the_new_key(settings, old, new):
    with pytest.raises(ValueError, match=f"'{old}' was renamed to '{new}'"):
        merge_config(settings(), {old: 3})


class _Scripted(BaseAgent):
    """Acts the next entry of ``actions``; draws one JAX seed per act."""

    def __init__(self, actions):
        super().__init__(None, gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
                         gym.spaces.Box(-np.inf, np.inf, (3,), np.float32))
        self.actions, self.seeds = list(actions), []

    def _act(self, observation, info):
        self.seeds.append(int(self.next_seed()))
        return self.actions.pop(0), {"note": 1.0}


def test_base_agent_times_clips_and_replaces_a_non_finite_action():
    agent = _Scripted([[5.0, -0.5], [np.nan, 0.0]])
    assert np.allclose(agent.act(np.zeros(3)), [1.0, -0.5])  # clipped into the box
    assert agent.last_info["failed"] is False and agent.last_info["note"] == 1.0
    assert agent.last_info["compute_time"] >= 0
    action = agent.act(np.zeros(3))
    assert np.all(action == 0.0) and action.dtype == np.float32
    assert agent.last_info["failed"] is True and "non-finite action" in agent.last_info["failure"]
    with pytest.raises(ValueError, match="shape"):
        agent.act(np.zeros(4))


def test_one_key_recipe_follows_the_reset_seed():
    first, second = _Scripted([[0.0, 0.0]] * 2), _Scripted([[0.0, 0.0]] * 2)
    for agent in (first, second):
        agent.reset(seed=7)
        agent.act(np.zeros(3))
        agent.act(np.zeros(3))
    assert first.seeds == second.seeds and first.seeds[0] != first.seeds[1]


def test_an_agent_without_settings_rejects_them():
    with pytest.raises(ValueError, match="takes no settings"):
        BaseAgent(None, gym.spaces.Discrete(2), gym.spaces.Discrete(2), settings={"x": 1})
