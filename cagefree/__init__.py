"""cagefree: Gymnasium environments and JAX planners from H. Nishimura's thesis (Stanford, 2021).

Importing the package registers every ``cagefree/…`` env id (idempotently).
"""
from __future__ import annotations

import gymnasium as gym

__version__ = "0.1.0"

ENV_IDS: dict[str, str] = {
    "cagefree/PedestrianCrossing-v0": "cagefree.envs.pedestrian_crossing:PedestrianCrossingEnv",
}


def _register() -> None:
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


_register()
