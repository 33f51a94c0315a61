"""BIC: an LQ reference follower projected onto the buffered input cell (Zhu & Alonso-Mora 2019), on any
``cagefree.protocols.BufferedCellModel`` (a planar double integrator among other agents).

Every call: the finite-horizon LQ input u₀ that follows the model's reference (backward Riccati recursion
plus the affine feedforward term; Lewis, Vrabie & Syrmos, *Optimal Control*, §4.4), then the input closest
to u₀ whose next position stays in the robot's buffered Voronoi cell among the others, then a rescale onto
‖u‖₂ ≤ ``control_limit``. Nothing is kept between calls.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cagefree.agents.base import BaseAgent, check_finite_inputs
from cagefree.config import Validated, param
from cagefree.protocols import BufferedCellModel


@dataclass(frozen=True)
class BICSettings(Validated):
    min_distance: float = param(0.8, gt=0, le=100,
        doc="safety distance; each buffered cell is retracted by half of it", unit="m", thesis="0.8")
    lq_steps: int = param(12, ge=1, le=1000,
        doc="LQ tracker horizon (N)", unit="steps of dto", thesis="12")


def double_integrator(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The exact planar double integrator over ``dt`` s on state (p, v): A (4, 4), B (4, 2)."""
    eye = np.eye(2)
    A = np.block([[eye, dt * eye], [np.zeros((2, 2)), eye]])
    B = np.vstack([0.5 * dt ** 2 * eye, dt * eye])
    return A, B


def lq_first_input(x0: np.ndarray, reference: np.ndarray, dt: float, position_weight: float,
                   control_weight: float) -> np.ndarray:
    """The first input (2,) of the finite-horizon LQ problem

        min ½ Σ_{k=1..N} w_p ‖p_k − reference_k‖² + ½ Σ_{k=0..N-1} w_u ‖u_k‖²

    on the double integrator from x0 = (p, v) (4,), with reference (N, 2) positions at steps k = 1..N and no
    velocity weight (Q = blkdiag(w_p I, 0), R = w_u I, S_N = Q).
    """
    A, B = double_integrator(dt)
    Q = np.diag([position_weight] * 2 + [0.0] * 2)
    R = control_weight * np.eye(2)
    r = np.concatenate([reference, np.zeros_like(reference)], axis=1)  # (N, 4) reference states
    S, s = Q, Q @ r[-1]                                                # S_N, v_N
    for k in range(len(r) - 1, 0, -1):                                 # S_k, v_k for k = N-1 .. 1
        K = np.linalg.solve(B.T @ S @ B + R, B.T @ S @ A)
        closed = A - B @ K
        S, s = A.T @ S @ closed + Q, closed.T @ s + Q @ r[k - 1]
    return -np.linalg.solve(B.T @ S @ B + R, B.T @ (S @ A @ x0 - s))


def buffered_input_cell(position: np.ndarray, velocity: np.ndarray, others: np.ndarray, dt: float,
                        min_distance: float) -> tuple[np.ndarray, np.ndarray]:
    """The inputs u with G u ≤ h, G (M, 2), h (M,): those whose next position p + v dt + ½ u dt² lies in the
    buffered Voronoi cell {x: aᵢᵀx ≤ aᵢᵀ(p + qᵢ)/2 − min_distance/2}, aᵢ = (qᵢ − p)/‖qᵢ − p‖, of the robot at
    p among the others qᵢ (P, 2) m. Rows with a non-finite entry, and others exactly at p, are skipped."""
    q = others[np.all(np.isfinite(others), axis=1)]
    offset = q - position
    distance = np.linalg.norm(offset, axis=1)
    keep = distance > 0
    a = offset[keep] / distance[keep, None]
    h = np.einsum("ij,ij->i", a, (position + q[keep]) / 2 - (position + velocity * dt)) - min_distance / 2
    return 0.5 * dt ** 2 * a, h


def project_onto_cell(u0: np.ndarray, G: np.ndarray, h: np.ndarray, tol: float = 1e-9
                      ) -> tuple[np.ndarray | None, bool]:
    """argmin ‖u − u0‖² s.t. G u ≤ h in the plane, in closed form -> (u (2,), projected), u None if the
    cell is empty.

    A convex quadratic in 2-D is minimised either at u0 (feasible), on one constraint line, or at a vertex
    where two lines meet: every such candidate is formed and the feasible one closest to u0 is taken
    (exact and deterministic, no iterative solver)."""
    if np.all(G @ u0 <= h + tol * (1 + np.abs(h))):
        return u0, False
    norm2 = np.einsum("ij,ij->i", G, G)
    on_lines = u0 - ((G @ u0 - h) / norm2)[:, None] * G                 # (M, 2) foot on each line
    i, j = np.triu_indices(len(h), k=1)
    det = G[i, 0] * G[j, 1] - G[i, 1] * G[j, 0]
    independent = np.abs(det) > 1e-12 * np.sqrt(norm2[i] * norm2[j])
    i, j, det = i[independent], j[independent], det[independent]
    vertices = np.stack([(h[i] * G[j, 1] - h[j] * G[i, 1]) / det,          # Cramer's rule, (pairs, 2)
                         (G[i, 0] * h[j] - G[j, 0] * h[i]) / det], axis=1)
    candidates = np.concatenate([on_lines, vertices])
    feasible = np.all(candidates @ G.T <= h + tol * (1 + np.abs(h)), axis=1)
    if not feasible.any():
        return None, True
    candidates = candidates[feasible]
    return candidates[np.argmin(np.sum((candidates - u0) ** 2, axis=1))], True


class BIC(BaseAgent):
    """Buffered input cell: the LQ input to the model's reference, projected onto the inputs that keep the
    next position inside the robot's buffered Voronoi cell among the others (replanned every call).

    ``last_info``: ``compute_time`` (s), ``infeasible`` (the cell is empty: the robot brakes instead),
    ``projected`` (the LQ input was outside the cell), ``num_constraints`` (others used), ``failed`` (a
    numerical failure of the LQ input: the robot brakes; ``failure`` gives the reason). A non-finite position,
    velocity or reference from ``cell_inputs`` raises ValueError; others' rows with a non-finite entry are
    skipped (see ``buffered_input_cell``).
    """

    Settings = BICSettings
    Model = BufferedCellModel

    def _act(self, obs: np.ndarray, info: dict | None) -> tuple[np.ndarray, dict[str, Any]]:
        """The (2,) input for this observation; ``info`` is passed to ``model.cell_inputs``."""
        m, dt = self.model, float(self.model.dto)
        position, velocity, others, reference = (np.asarray(x, np.float64)
                                                 for x in m.cell_inputs(obs, {} if info is None else info))
        check_finite_inputs({"position": position, "velocity": velocity, "reference": reference},
                            "BIC: cell_inputs ", info)
        steps = self.settings.lq_steps  # the horizon: the first lq_steps rows, the last one held if fewer
        reference = reference.reshape(-1, 2)[:steps]
        if not len(reference):
            raise ValueError(f"{type(m).__name__}.cell_inputs returned no reference positions")
        reference = np.concatenate([reference, np.repeat(reference[-1:], steps - len(reference), axis=0)])
        G, h = buffered_input_cell(position, velocity, others.reshape(-1, 2), dt, self.settings.min_distance)
        try:
            u0 = lq_first_input(np.concatenate([position, velocity]), reference, dt, m.position_weight,
                                m.control_weight)
        except np.linalg.LinAlgError:
            u0 = np.full(2, np.nan)
        failure = None if np.all(np.isfinite(u0)) else f"non-finite LQ input {u0.tolist()}: braked"
        u, projected = (None, False) if failure else project_onto_cell(u0, G, h)
        infeasible = u is None or not np.all(np.isfinite(u))
        if infeasible:  # empty cell (or a numerical failure): brake
            u = -velocity / dt
        norm = np.linalg.norm(u)
        if np.isfinite(norm) and norm > m.control_limit:  # a non-finite input (overflow) is BaseAgent's fallback
            u = u * (m.control_limit / norm)
        return u, {"infeasible": bool(infeasible or not np.isfinite(norm)), "projected": bool(projected),
                   "num_constraints": len(h), **({"failure": failure} if failure else {})}
