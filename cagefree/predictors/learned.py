"""A learned multimodal trajectory predictor: a mixture density network over constant-velocity residuals.

Model. Each agent's history (H = ``obs`` positions, last = most recent) is put in its own frame: origin at the
last position, x axis along the last displacement (rotation-invariant by construction; a still agent keeps the
world axes). In that frame the constant-velocity extrapolation is ``c_t = (t·s, 0)``, t = 1..T, with ``s`` the
length of the last displacement, and the network predicts the residual ``r = future − c`` (T, 2) as a mixture
of K Gaussians. Component k: weight ``π_k``, mean ``μ_k`` (T, 2) and a noise whose per-step increments follow
an AR(1) process per axis,

    e = r − μ_k,   Δe_t = e_t − e_{t−1} (e_0 = 0),   Δe_t = ρ_k Δe_{t−1} + σ_{k,t} ε_t,   ε_t ~ N(0, I₂),

so ρ = 0 is a random walk in position and ρ → 1 one in velocity (the constant-velocity predictor's noise);
the network picks both per component. The map ε → e is unit lower triangular, hence the exact log-density is
``Σ log N(ε_t) − Σ log σ_{k,t}`` and the mixture's is a log-sum-exp over k (``log_prob``). Sampling draws a
component per sample and one ε sequence (``sample``). Network: an MLP (SiLU) of the local history
(H − 1 points scaled by ``1 / feature_scale``) to K·(1 + 2T + 2T + 2) outputs.

Why this architecture (against a CVAE in the style of Trajectron++ / SocialVAE, or a diffusion or flow model):
  * Training is a plain maximum-likelihood fit of a small MLP on (history, future) pairs: no encoder, no
    KL annealing, no posterior collapse, no noise schedule. A split trains in 2–3 minutes on 2 shared CPU
    cores (``cagefree predictors train``).
  * Sampling is one forward pass per agent (not per sample) plus a component draw and a 12-step linear
    filter of Gaussian draws per sample: 30 samples for 64 agents take about 3 ms on one core after
    compilation, most of it drawing the normals, as for constant velocity (a diffusion model needs tens of
    network passes per sample, a CVAE one decoder pass per sample).
  * The likelihood is exact (a CVAE gives a bound, a diffusion model only an estimate), so the negative
    log-likelihood of the truth is reported as is; a planner that uses every sample (RSSAC) is scored on
    the whole distribution, not on its best sample.
  * Predicting residuals of constant velocity makes the untrained network (μ = 0) the constant-velocity
    baseline, and keeps what it regresses small and alike across scenes.
Interactions with neighbours are left out: on ETH/UCY they move best-of-20 errors little (Schöller et al.
2020, "What the constant velocity model can teach us"), and without them every agent is predicted
independently, so the input is only its own history, as for the other predictors.

Augmentation: the agent frame makes rotation augmentation a no-op, so training mirrors the frame (y → −y,
probability ½) and scales each window by a factor ``exp(U(−a, a))``, ``a = log(scale_augment)``, which
stands in for faster and slower walkers than the training scenes have.

Inference is pure JAX on a params pytree (a dict of arrays) stored as ``.npz`` with its layout in a ``.json``
beside it (``save`` / ``load``); no flax or optax. Training (``fit``) needs ``optax``.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.predictors.constant_velocity import check_histories, check_num_samples

FORMAT = "cagefree.mdn-cv-residual"  # the layout's "format"; bumped with "version" when the pytree changes
VERSION = 1
LOG_2PI = math.log(2.0 * math.pi)


@dataclasses.dataclass(frozen=True)
class Layout:
    """The network's shape and the data conventions its weights were trained for (stored as JSON)."""

    obs: int = 8                     # history length H (positions)
    horizon: int = 12                # predicted steps T
    dt: float = 0.4                  # s per step
    hidden: tuple[int, ...] = (128, 128)
    components: int = 6              # K
    feature_scale: float = 2.0       # m: local history positions are divided by it
    output_scale: float = 1.0        # m: the network's residual means are multiplied by it
    min_sigma: float = 0.01          # m, lower bound of the increments' std (the files round to 1 cm)

    @property
    def input_dim(self) -> int:
        return 2 * (self.obs - 1)

    @property
    def output_dim(self) -> int:
        return self.components * (1 + 4 * self.horizon + 2)

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "hidden": list(self.hidden)}

    @classmethod
    def from_json(cls, data: Mapping) -> "Layout":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"unknown layout keys {sorted(unknown)}: expected some of {sorted(names)}")
        return cls(**{**data, "hidden": tuple(data.get("hidden", cls.hidden))})


# -- the agent frame ----------------------------------------------------------------------------------
def agent_frame(histories):
    """(..., H, 2) histories -> (origin (..., 2), heading (..., 2) unit vector, step length s (...)):
    the last position, the direction of the last displacement ((1, 0) if it is shorter than 1e-6) and its
    length."""
    d = histories[..., -1, :] - histories[..., -2, :]
    s = jnp.sqrt(jnp.sum(d * d, axis=-1))
    still = s < 1e-6
    heading = jnp.where(still[..., None], jnp.array([1.0, 0.0], histories.dtype),
                        d / jnp.where(still, 1.0, s)[..., None])
    return histories[..., -1, :], heading, s


def to_local(points, origin, heading):
    """World points (..., N, 2) -> the frame (origin (..., 2), heading (..., 2))."""
    q = points - origin[..., None, :]
    c, s = heading[..., None, 0], heading[..., None, 1]
    return jnp.stack([c * q[..., 0] + s * q[..., 1], -s * q[..., 0] + c * q[..., 1]], axis=-1)


def to_world(points, origin, heading):
    """Local points (..., N, 2) -> world points (inverse of ``to_local``); extra sample axes between the
    frame's batch axes and N are allowed if origin/heading are broadcast by the caller."""
    c, s = heading[..., None, 0], heading[..., None, 1]
    x, y = points[..., 0], points[..., 1]
    return jnp.stack([c * x - s * y, s * x + c * y], axis=-1) + origin[..., None, :]


def cv_local(s, horizon: int, dtype):
    """The constant-velocity extrapolation in the agent frame: (...,) step lengths -> (..., T, 2)."""
    t = jnp.arange(1, horizon + 1, dtype=dtype)
    return jnp.stack([s[..., None] * t, jnp.zeros_like(s[..., None] * t)], axis=-1)


# -- network ------------------------------------------------------------------------------------------
def init_params(key: jax.Array, layout: Layout) -> dict[str, jnp.ndarray]:
    """LeCun-normal weights, zero biases; the last layer starts at 1 % of that scale, so the untrained model is
    close to constant velocity with equal weights and increments of about 0.1 m per step."""
    sizes = (layout.input_dim, *layout.hidden, layout.output_dim)
    params = {}
    keys = jax.random.split(key, len(sizes) - 1)
    for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
        scale = 1.0 / math.sqrt(n_in) if i < len(sizes) - 2 else 0.01 / math.sqrt(n_in)
        params[f"w{i}"] = scale * jax.random.normal(k, (n_in, n_out), jnp.float32)
        params[f"b{i}"] = jnp.zeros((n_out,), jnp.float32)
    return params


def heads(params: Mapping[str, jnp.ndarray], local_history, layout: Layout):
    """Local histories (..., H, 2) -> mixture parameters: log-weights (..., K) (normalised), means (..., K, T, 2),
    increment stds (..., K, T, 2), AR coefficients (..., K, 2)."""
    x = local_history[..., :-1, :].reshape(*local_history.shape[:-2], layout.input_dim) / layout.feature_scale
    n = len(layout.hidden)
    for i in range(n):
        x = jax.nn.silu(x @ params[f"w{i}"] + params[f"b{i}"])
    out = x @ params[f"w{n}"] + params[f"b{n}"]
    k, t = layout.components, layout.horizon
    out = out.reshape(*out.shape[:-1], k, 1 + 4 * t + 2)
    logits = out[..., 0]
    mean = layout.output_scale * out[..., 1:1 + 2 * t].reshape(*out.shape[:-1], t, 2)
    sigma = layout.min_sigma + jax.nn.softplus(out[..., 1 + 2 * t:1 + 4 * t] + math.log(math.e ** 0.1 - 1.0))
    sigma = sigma.reshape(*out.shape[:-1], t, 2)                      # starts near 0.1 m per step
    rho = jax.nn.sigmoid(out[..., 1 + 4 * t:])                        # (..., K, 2) in (0, 1)
    return jax.nn.log_softmax(logits, axis=-1), mean, sigma, rho


def mixture_log_prob(log_w, mean, sigma, rho, residual):
    """log p(residual (..., T, 2)) under the mixture (heads' outputs, batch axes ...) -> (...)."""
    e = residual[..., None, :, :] - mean                               # (..., K, T, 2)
    de = jnp.diff(e, axis=-2, prepend=jnp.zeros_like(e[..., :1, :]))
    w = de - rho[..., None, :] * jnp.concatenate([jnp.zeros_like(de[..., :1, :]), de[..., :-1, :]], axis=-2)
    z = w / sigma
    per = -0.5 * jnp.sum(z * z + LOG_2PI, axis=(-2, -1)) - jnp.sum(jnp.log(sigma), axis=(-2, -1))
    return jax.nn.logsumexp(log_w + per, axis=-1)


def ar_matrix(rho, horizon: int):
    """(..., 2) AR coefficients -> (..., 2, T, T) lower-triangular G with e = G w per axis
    (G[t, j] = Σ_{i=j..t} ρ^{i−j}): the explicit linear map of ``ar_noise``, for checks."""
    lag = jnp.arange(horizon)[:, None] - jnp.arange(horizon)[None, :]        # t − j
    powers = rho[..., None] ** jnp.arange(horizon, dtype=rho.dtype)           # (..., 2, T)
    a = jnp.where(lag >= 0, jnp.take(powers, jnp.clip(lag, 0, horizon - 1), axis=-1), 0.0)  # (..., 2, T, T)
    return jnp.cumsum(a, axis=-2)


def ar_noise(w, rho):
    """Increments' AR(1) filter and the cumulative sum: w (..., T, 2) i.i.d. scaled draws, rho (..., 2) ->
    e (..., T, 2) with Δe_t = ρ Δe_{t−1} + w_t, e_t = Σ_{i≤t} Δe_i (unrolled over the static T)."""
    d, e, out = jnp.zeros_like(w[..., 0, :]), jnp.zeros_like(w[..., 0, :]), []
    for t in range(w.shape[-2]):
        d = rho * d + w[..., t, :]
        e = e + d
        out.append(e)
    return jnp.stack(out, axis=-2)


def sample_local(params, layout: Layout, key, local_history, num_samples: int):
    """(P, H, 2) local histories -> (P, M, T, 2) sampled local residuals of constant velocity."""
    log_w, mean, sigma, rho = heads(params, local_history, layout)
    p, t = local_history.shape[0], layout.horizon
    k_comp, k_eps = jax.random.split(key)
    comp = jax.random.categorical(k_comp, log_w[:, None, :], shape=(p, num_samples))   # (P, M)
    one_hot = jax.nn.one_hot(comp, layout.components, dtype=local_history.dtype)      # exact selection, as a
    take = lambda a: jnp.einsum("pmk,pk...->pm...", one_hot, a)                       # product (faster than a gather)
    eps = jax.random.normal(k_eps, (p, num_samples, t, 2), local_history.dtype)
    return take(mean) + ar_noise(take(sigma) * eps, take(rho))


@functools.partial(jax.jit, static_argnames=("layout", "num_samples"))
def _sample(params, layout: Layout, key, histories, num_samples: int):
    origin, heading, s = agent_frame(histories)
    local = to_local(histories, origin, heading)
    r = sample_local(params, layout, key, local, num_samples)                    # (P, M, T, 2)
    future = r + cv_local(s, layout.horizon, histories.dtype)[:, None]
    return to_world(future, origin[:, None], heading[:, None])


@functools.partial(jax.jit, static_argnames=("layout",))
def _mean(params, layout: Layout, histories):
    origin, heading, s = agent_frame(histories)
    log_w, mean, _, _ = heads(params, to_local(histories, origin, heading), layout)
    future = jnp.einsum("pk,pkta->pta", jnp.exp(log_w), mean) + cv_local(s, layout.horizon, histories.dtype)
    return to_world(future, origin, heading)


@functools.partial(jax.jit, static_argnames=("layout",))
def _log_prob(params, layout: Layout, histories, futures):
    origin, heading, s = agent_frame(histories)
    local_future = to_local(futures, origin, heading) - cv_local(s, layout.horizon, histories.dtype)
    return mixture_log_prob(*heads(params, to_local(histories, origin, heading), layout), local_future)


def params_digest(params: Mapping[str, Any]) -> str:
    """sha256 over the arrays' names, dtypes, shapes and bytes (independent of the .npz container)."""
    h = hashlib.sha256()
    for name in sorted(params):
        a = np.ascontiguousarray(np.asarray(params[name]))
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


class LearnedPredictor:
    """Samples of future positions from a trained mixture density network (module docstring).

    ``sample(key, histories (P, H, 2), M) -> (P, M, T, 2)`` world positions, as the other predictors;
    ``mean`` the mixture mean (P, T, 2); ``log_prob(histories, futures (P, T, 2)) -> (P,)`` nats (the exact
    density of the T·2 future coordinates, m). H must equal ``layout.obs`` (the network's input).
    Hashable and comparable by its weights' digest (planners that close over it share compiled code).
    """

    def __init__(self, params: Mapping[str, Any], layout: Layout, info: Mapping[str, Any] | None = None):
        self.params = {k: jnp.asarray(v, jnp.float32) for k, v in params.items()}
        self.layout = layout
        self.info = dict(info or {})
        self.digest = params_digest(self.params)
        n = len(layout.hidden) + 1
        sizes = (layout.input_dim, *layout.hidden, layout.output_dim)
        for i in range(n):
            for name, shape in ((f"w{i}", (sizes[i], sizes[i + 1])), (f"b{i}", (sizes[i + 1],))):
                if name not in self.params or self.params[name].shape != shape:
                    got = self.params[name].shape if name in self.params else "missing"
                    raise ValueError(f"params[{name!r}] must have shape {shape} for layout {layout}, got {got}")

    dt = property(lambda self: self.layout.dt)
    horizon = property(lambda self: self.layout.horizon)

    def __hash__(self) -> int:
        return hash((type(self).__name__, self.digest, self.layout))

    def __eq__(self, other) -> bool:
        return isinstance(other, LearnedPredictor) and (self.digest, self.layout) == (other.digest, other.layout)

    def __repr__(self) -> str:
        name = self.info.get("held_out")
        return f"LearnedPredictor({'held_out=' + repr(name) + ', ' if name else ''}digest={self.digest[:12]})"

    def _check(self, histories) -> jnp.ndarray:
        h = check_histories(histories, self.layout.obs, f"LearnedPredictor (obs={self.layout.obs})")
        if h.shape[1] != self.layout.obs:
            raise ValueError(f"histories have H={h.shape[1]} measurements; this LearnedPredictor was trained on "
                             f"H = {self.layout.obs} (pass the last {self.layout.obs})")
        return h.astype(jnp.float32)

    def sample(self, key: jax.Array, histories, num_samples: int) -> jnp.ndarray:
        """(P, H, 2) measured positions -> (P, num_samples, T, 2) sampled future positions (float32).
        Deterministic given ``key``."""
        return _sample(self.params, self.layout, key, self._check(histories), check_num_samples(num_samples))

    def mean(self, histories) -> jnp.ndarray:
        """(P, H, 2) -> (P, T, 2) the mixture's mean future positions."""
        return _mean(self.params, self.layout, self._check(histories))

    def log_prob(self, histories, futures) -> jnp.ndarray:
        """log-density (nats) of the true futures (P, T, 2) given histories (P, H, 2) -> (P,)."""
        h = self._check(histories)
        futures = jnp.asarray(futures, jnp.float32)
        if futures.shape != (h.shape[0], self.layout.horizon, 2):
            raise ValueError(f"futures must have shape (P, T, 2) = {(h.shape[0], self.layout.horizon, 2)}, "
                             f"got {futures.shape}")
        return _log_prob(self.params, self.layout, h, futures)

    # -- files --------------------------------------------------------------------------------------
    def save(self, path: str | Path, info: Mapping[str, Any] | None = None) -> Path:
        """Write ``<path>.npz`` (the params) and ``<path>.json`` (format, layout, the npz's sha256, ``info``);
        returns the json path."""
        path = Path(path).with_suffix("")
        path.parent.mkdir(parents=True, exist_ok=True)
        npz = path.with_suffix(".npz")
        with open(npz, "wb") as f:  # fixed member order, no timestamps that matter to np.load
            np.savez(f, **{k: np.asarray(v) for k, v in sorted(self.params.items())})
        meta = {"format": FORMAT, "version": VERSION, "layout": self.layout.to_json(),
                "weights": npz.name, "sha256": hashlib.sha256(npz.read_bytes()).hexdigest(),
                "params_digest": self.digest, **dict(info if info is not None else self.info)}
        path.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
        return path.with_suffix(".json")

    @classmethod
    def load(cls, path: str | Path, verify: bool = True) -> "LearnedPredictor":
        """Read ``<path>.json`` and the ``.npz`` it names (``path`` may name either); checks the format and,
        with ``verify``, the npz's sha256 (ValueError on a mismatch)."""
        path = Path(path)
        meta_path = path.with_suffix(".json")
        if not meta_path.is_file():
            raise FileNotFoundError(f"no predictor layout {meta_path} (expected a .json beside the .npz weights)")
        meta = json.loads(meta_path.read_text())
        if meta.get("format") != FORMAT or meta.get("version") != VERSION:
            raise ValueError(f"{meta_path} is not a {FORMAT} v{VERSION} layout (format={meta.get('format')!r}, "
                             f"version={meta.get('version')!r})")
        npz = meta_path.parent / meta["weights"]
        data = npz.read_bytes()
        if verify and hashlib.sha256(data).hexdigest() != meta["sha256"]:
            raise ValueError(f"{npz}: sha256 {hashlib.sha256(data).hexdigest()} does not match {meta_path}'s "
                             f"{meta['sha256']} (a changed or truncated weights file)")
        with np.load(npz) as z:
            params = {k: z[k] for k in z.files}
        info = {k: v for k, v in meta.items() if k not in ("format", "version", "layout", "weights")}
        return cls(params, Layout.from_json(meta["layout"]), info)


# -- training ----------------------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("horizon",))
def _local_pairs(h, f, horizon: int):
    origin, heading, s = agent_frame(h)
    return to_local(h, origin, heading), to_local(f, origin, heading) - cv_local(s, horizon, h.dtype)


def local_pairs(histories, futures, horizon: int):
    """World windows (N, H, 2), (N, T, 2) -> the network's training pairs: local histories (N, H, 2) and
    local residuals of constant velocity (N, T, 2), float32 NumPy."""
    h, f = jnp.asarray(histories, jnp.float32), jnp.asarray(futures, jnp.float32)
    return tuple(np.asarray(a) for a in _local_pairs(h, f, horizon))


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """Optimisation settings of ``fit`` (stored with the weights)."""

    steps: int = 10000
    batch_size: int = 256
    learning_rate: float = 2e-3       # peak of a cosine decay with linear warm-up
    warmup_steps: int = 200
    weight_decay: float = 1e-4        # AdamW
    clip_norm: float = 1.0
    scale_augment: float = 1.7        # windows scaled by exp(U(−log a, log a)); 1 = off
    mirror: bool = True               # flip local y with probability ½
    eval_every: int = 500             # steps between validation losses
    seed: int = 0


def augment(key, local_h, local_r, settings: FitSettings):
    """Random mirror and scale of local windows (B, H, 2), (B, T, 2) (both linear in the frame)."""
    k1, k2 = jax.random.split(key)
    b = local_h.shape[0]
    flip = jnp.where(jax.random.bernoulli(k1, 0.5, (b,)) & settings.mirror, -1.0, 1.0)
    a = math.log(settings.scale_augment)
    scale = jnp.exp(jax.random.uniform(k2, (b,), minval=-a, maxval=a)) if a > 0 else jnp.ones((b,))
    m = jnp.stack([scale, scale * flip], axis=-1)[:, None, :]
    # the CV part of the residual scales too: the local residual of a scaled window is the scaled residual
    return local_h * m, local_r * m


@functools.lru_cache(maxsize=16)
def _optimizer(settings: FitSettings):
    """AdamW with a warm-up cosine schedule and gradient clipping (one object per settings, so that the jitted
    step below is compiled once per settings and shapes)."""
    import optax  # training only: inference needs no optax

    schedule = optax.warmup_cosine_decay_schedule(0.0, settings.learning_rate, min(settings.warmup_steps, settings.steps),
                                                  settings.steps, settings.learning_rate * 0.01)
    return optax.chain(optax.clip_by_global_norm(settings.clip_norm),
                       optax.adamw(schedule, weight_decay=settings.weight_decay))


def _nll(params, local_h, local_r, layout: Layout):
    return -jnp.mean(mixture_log_prob(*heads(params, local_h, layout), local_r))


_val_nll = jax.jit(_nll, static_argnames=("layout",))


@functools.partial(jax.jit, static_argnames=("layout", "settings"))
def _train_step(params, state, key, local_h, local_r, layout: Layout, settings: FitSettings):
    import optax

    k_idx, k_aug = jax.random.split(key)
    idx = jax.random.randint(k_idx, (settings.batch_size,), 0, local_h.shape[0])
    h, r = augment(k_aug, local_h[idx], local_r[idx], settings)
    value, grad = jax.value_and_grad(_nll)(params, h, r, layout)
    updates, state = _optimizer(settings).update(grad, state, params)
    return optax.apply_updates(params, updates), state, value


def fit(train: tuple[np.ndarray, np.ndarray], val: tuple[np.ndarray, np.ndarray], layout: Layout,
        settings: FitSettings = FitSettings(), progress: Callable[[int, dict], None] | None = None
        ) -> tuple[LearnedPredictor, dict]:
    """Maximum-likelihood training on world windows ``train = (histories (N, H, 2), futures (N, T, 2))`` with
    AdamW (optax), minibatches drawn with replacement from ``settings.seed``; ``val`` windows are scored
    every ``eval_every`` steps and the params with the lowest validation NLL are kept. Deterministic given the
    seed (on one machine and XLA version). ``progress(step, record)`` is called after each evaluation.

    Returns the predictor and a history dict (``steps``, ``train_nll``, ``val_nll`` per evaluation, nats per
    window; ``initial_val_nll``, ``best_val_nll``, ``best_step``, ``seconds``).
    """
    if settings.steps < 1 or settings.batch_size < 1 or settings.eval_every < 1:
        raise ValueError(f"fit needs steps, batch_size and eval_every >= 1, got {settings}")
    th, tr = local_pairs(*train, layout.horizon)
    vh, vr = local_pairs(*val, layout.horizon)
    if len(th) == 0 or len(vh) == 0:
        raise ValueError(f"fit needs training and validation windows, got {len(th)} and {len(vh)}")
    key = jax.random.key(settings.seed)
    key, k_init = jax.random.split(key)
    params = init_params(k_init, layout)
    state = _optimizer(settings).init(params)
    th, tr, vh, vr = map(jnp.asarray, (th, tr, vh, vr))
    history = {"steps": [], "train_nll": [], "val_nll": []}
    initial = float(_val_nll(params, vh, vr, layout))
    best, best_loss, best_step, running, count = params, initial, 0, 0.0, 0
    t0 = time.perf_counter()
    for i in range(1, settings.steps + 1):
        params, state, value = _train_step(params, state, jax.random.fold_in(key, i), th, tr, layout, settings)
        running, count = running + float(value), count + 1
        if i % settings.eval_every == 0 or i == settings.steps:
            v = float(_val_nll(params, vh, vr, layout))
            history["steps"].append(i)
            history["train_nll"].append(running / count)
            history["val_nll"].append(v)
            running, count = 0.0, 0
            if v < best_loss:
                best, best_loss, best_step = params, v, i
            if progress is not None:
                progress(i, {"train_nll": history["train_nll"][-1], "val_nll": v, "best_val_nll": best_loss})
    history.update(best_step=best_step, best_val_nll=best_loss, initial_val_nll=initial,
                   seconds=time.perf_counter() - t0)
    return LearnedPredictor(jax.device_get(best), layout), history
