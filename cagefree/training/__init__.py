"""Training learned baselines: Stable-Baselines3 from RL Zoo recipes (``sb3``), a JAX-native trainer over the
functional envs (``jax``), and the model files both write (``files``)."""
from cagefree.training.files import (MAX_MODEL_BYTES, check_sha256, model_file, read_model, read_sidecar,
                                     sidecar_path, space_from_json, space_to_json, verify_model)
from cagefree.training.sb3 import ALGORITHMS, hyperparameters, parse_kwargs, train

__all__ = ["ALGORITHMS", "MAX_MODEL_BYTES", "check_sha256", "hyperparameters", "model_file", "parse_kwargs",
           "read_model", "read_sidecar", "sidecar_path", "space_from_json", "space_to_json", "train",
           "verify_model"]
