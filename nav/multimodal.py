"""The multi-modal agent: a feature-level gate trained with the Q-network, and decision-level
fusion of per-modality Q values at act time.

Feature level (:class:`FeatureGate`, :class:`MultiModalAgent`)
    The env's observation (``nav.env.observation_layout``) carries a geometric feature, the fused
    occupancy of the drone's own level (the dz = 0 plane of the patch, (2rx+1)(2ry+1) values),
    and a semantic one, vision's dynamic-obstacle flags on the same plan cells in the same
    order. :class:`FeatureGate` fuses them with :class:`nav.fusion.GatedFusion`,
    f = α ⊙ f_geo + (1 − α) ⊙ f_sem, α = σ(W_g [f_geo, f_sem] + b_g), and writes f in place of
    the flags block, so the Q-network's input keeps the observation's length.
    :class:`MultiModalAgent` puts the gate in front of the usual Linear/ReLU stack
    (``online = Sequential(FeatureGate, Linear, ReLU, ...)``): the TD loss trains W_g together
    with the network, and the target network carries its own copy of the gate.
Decision level (:class:`DecisionFusionQ`, :func:`modality_act_input`)
    At act time, Q(s, a) = Σ_i w_i·Q(s^(i), a) over the per-modality states s^(i) of
    :meth:`nav.env.UAVGridEnv.modality_states` with the data-level confidence weights
    ``info["decision_weights"]`` (inverse-variance, summing to 1).
    ``agent.q_function = DecisionFusionQ(agent.network_q)`` and
    ``run_episode(..., act_input=modality_act_input)`` on an env made with
    ``modality_states=True`` wire it; the replay buffer still stores the fused observation.

>>> import torch
>>> from nav.env import observation_layout
>>> gate = FeatureGate(observation_layout((1, 1, 1)))
>>> gate(torch.zeros(2, 27 + 9 + 7)).shape
torch.Size([2, 43])
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from nav.agents import DQNAgent, DQNConfig
from nav.env import ObservationField, observation_layout
from nav.fusion import GatedFusion


class FeatureGate(nn.Module):
    """Gated fusion of the level-plane occupancy and the dynamic flags (module doc).

    Parameters
    ----------
    layout : sequence of ObservationField
        The observation's blocks (:func:`nav.env.observation_layout`); must have
        ``occupancy`` and ``dynamic_flags``.

    Shapes: input (B, obs_dim), output (B, obs_dim), the flags block replaced by f.
    """

    plane_index: torch.Tensor  # a buffer: the level plane's indices in the observation

    def __init__(self, layout: Sequence[ObservationField]) -> None:
        super().__init__()
        fields = {f.name: f for f in layout}
        if "occupancy" not in fields or "dynamic_flags" not in fields:
            raise ValueError("layout must have 'occupancy' and 'dynamic_flags' blocks")
        occ, flags = fields["occupancy"], fields["dynamic_flags"]
        n_plane = flags.stop - flags.start
        n_occ = occ.stop - occ.start
        if n_occ % n_plane != 0:
            raise ValueError(f"occupancy ({n_occ}) is not a whole number of planes ({n_plane})")
        levels = n_occ // n_plane  # 2rz + 1, patch order ((dx, dy), dz)
        plane = occ.start + np.arange(n_plane) * levels + levels // 2
        self.register_buffer("plane_index", torch.as_tensor(plane, dtype=torch.long))
        self.flags = slice(flags.start, flags.stop)
        self.obs_dim = layout[-1].stop
        self.fusion = GatedFusion(n_plane)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) -> (B, obs_dim) with the fused plane in the flags block."""
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"FeatureGate expects (..., {self.obs_dim}), got {tuple(obs.shape)}")
        f_geo = obs.index_select(-1, self.plane_index)
        f_sem = obs[..., self.flags]
        fused = self.fusion(f_geo, f_sem)
        return torch.cat([obs[..., : self.flags.start], fused, obs[..., self.flags.stop :]], -1)

    def gate(self, obs: torch.Tensor) -> torch.Tensor:
        """α of the observations (B, n_plane)."""
        f_geo = obs.index_select(-1, self.plane_index)
        return self.fusion(f_geo, obs[..., self.flags], return_gate=True)[1]


class MultiModalAgent(DQNAgent):
    """A :class:`DQNAgent` whose networks start with a :class:`FeatureGate` (module doc).

    ``patch_half`` must be the env's (default (4, 4, 1)); the gate's parameters are seeded from
    the agent's seed. :attr:`mlp` is the Linear/ReLU part (what the accelerator can hold; the
    gate stays digital).
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        config: DQNConfig | None = None,
        seed: int = 0,
        patch_half: Sequence[int] = (4, 4, 1),
    ) -> None:
        super().__init__(obs_dim, n_actions, config, seed)
        layout = observation_layout(patch_half)
        if layout[-1].stop != self.obs_dim:
            raise ValueError(
                f"patch_half {tuple(patch_half)} gives obs_dim {layout[-1].stop}, "
                f"not {self.obs_dim}"
            )
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed + 0x6A7E)
            gate = FeatureGate(layout)
        self.online = nn.Sequential(gate, *self.online)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        # the same optimizer class and hyperparameters, now over the gate's parameters too
        self.optimizer = type(self.optimizer)(self.online.parameters(), **self.optimizer.defaults)

    @property
    def feature_gate(self) -> FeatureGate:
        """The online network's gate."""
        gate = self.online[0]
        if not isinstance(gate, FeatureGate):
            raise TypeError(f"online network starts with {type(gate).__name__}, not FeatureGate")
        return gate

    @property
    def mlp(self) -> nn.Sequential:
        """The online Linear/ReLU stack after the gate."""
        # a Sequential's slice is a Sequential; torch types __getitem__ as Sequential | Module
        return cast(nn.Sequential, self.online[1:])

    def linear_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """``(weight, bias)`` of the MLP's Linear layers (the gate's excluded)."""
        return [
            (m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy())
            for m in self.mlp
            if isinstance(m, nn.Linear)
        ]


class DecisionFusionQ:
    """Act-time Q function Σ_i w_i·Q(s^(i), ·) (module doc).

    Parameters
    ----------
    base : callable
        Per-modality Q values: (M, obs_dim) -> (M, n_actions), e.g. ``agent.network_q`` or a
        :class:`nav.mdqn.MemristiveQ`. Modalities of weight 0 are not evaluated.

    Called with ``(states (M, obs_dim), weights (M,))`` — what :func:`modality_act_input`
    returns.

    >>> fuse = DecisionFusionQ(lambda s: s[:, :2] * 10.0)
    >>> fuse((np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([0.25, 0.75]))).tolist()
    [2.5, 7.5]
    """

    def __init__(self, base: Callable[[Any], Any]) -> None:
        if not callable(base):
            raise ValueError(f"base must be callable, got {base!r}")
        self.base = base

    def __call__(self, x: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """Fused Q values (n_actions,)."""
        states, weights = (np.asarray(v, dtype=float) for v in x)
        if states.ndim != 2 or weights.shape != (states.shape[0],):
            raise ValueError(
                f"expected states (M, D) and weights (M,), got {states.shape} and {weights.shape}"
            )
        if np.any(weights < 0) or not np.isclose(weights.sum(), 1.0):
            raise ValueError(f"weights must be >= 0 and sum to 1, got {weights.tolist()}")
        used = np.flatnonzero(weights > 0)
        q = np.asarray(self.base(states[used].astype(np.float32)), dtype=float)
        return weights[used] @ q.reshape(len(used), -1)


def modality_act_input(obs: Any, info: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """``(info["modality_states"], info["decision_weights"])`` for :class:`DecisionFusionQ`
    (the env must be made with ``modality_states=True``)."""
    if "modality_states" not in info:
        raise ValueError(
            "info has no 'modality_states': make the env with modality_states=True for "
            "decision-level fusion"
        )
    return np.asarray(info["modality_states"]), np.asarray(info["decision_weights"])
