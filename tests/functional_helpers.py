"""Shared checks for the functional-env tests: whole episodes of a functional env in one compiled call, class-env
episodes under the same policy, and the 3-standard-error agreement test."""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np


def functional_episodes(env, params, policy: Callable, num: int, seed: int, metric: str,
                        reduce: Callable = jnp.min) -> tuple[np.ndarray, np.ndarray]:
    """Returns and the reduced ``info[metric]`` of ``num`` functional episodes of length
    ``params.max_steps_in_episode`` (one ``jit(vmap(scan))``); ``policy(key, obs) -> action``."""
    T = int(params.max_steps_in_episode)

    def episode(key):
        k0, key = jax.random.split(key)
        obs, state = env.reset(k0, params)

        def body(carry, k):
            obs, state = carry
            ka, ks = jax.random.split(k)
            obs, state, reward, terminated, truncated, info = env.step(ks, state, policy(ka, obs), params)
            return (obs, state), (reward, info[metric], terminated | truncated)

        _, (rewards, values, done) = jax.lax.scan(body, (obs, state), jax.random.split(key, T))
        alive = jnp.cumsum(done) - done == 0  # steps up to and including the first episode end
        return jnp.sum(rewards * alive), reduce(jnp.where(alive, values, values[0]))

    returns, metrics = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(seed), num))
    return np.asarray(returns, np.float64), np.asarray(metrics, np.float64)


def class_episodes(env, policy: Callable, num: int, seed: int, metric: str,
                   reduce: Callable = np.min) -> tuple[np.ndarray, np.ndarray]:
    """Returns and the reduced ``info[metric]`` of ``num`` seeded class-env episodes;
    ``policy(rng, obs) -> action`` with a NumPy generator."""
    rng = np.random.default_rng(seed)
    returns, metrics = [], []
    for i in range(num):
        obs, _ = env.reset(seed=seed + i)
        total, values = 0.0, []
        for _ in range(1_000_000):
            obs, reward, terminated, truncated, info = env.step(policy(rng, obs))
            total += reward
            values.append(info[metric])
            if terminated or truncated:
                break
        returns.append(total)
        metrics.append(reduce(np.asarray(values)))
    return np.asarray(returns), np.asarray(metrics)


def assert_same_mean(a: np.ndarray, b: np.ndarray, what: str, k: float = 3.0) -> None:
    """|mean(a) − mean(b)| within k standard errors of the difference."""
    se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    diff = abs(a.mean() - b.mean())
    assert diff <= k * se + 1e-9 * max(1.0, abs(a.mean())), (
        f"{what}: functional mean {a.mean():.6g} vs class mean {b.mean():.6g} differ by {diff:.3g} > {k}·SE "
        f"({se:.3g})")
