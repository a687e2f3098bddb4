"""M-DQN: the navigation Q-network on the memristive accelerator, three ways.

(a) **Ex situ** — train in software, program the trained network onto
    :class:`accel.network.MemristiveMLP` with the chosen non-idealities, and act through it:
    :func:`program_agent` builds the hardware network, :class:`MemristiveQ` is the act-time
    Q function (``agent.q_function = MemristiveQ(net)``) that keeps the inference ledger, and
    :func:`ex_situ_evaluation` flies greedy episodes and reports success, path length and the
    inference energy and latency per step.
(b) **Hardware-aware training** — :class:`HardwareAwareAgent` trains with weight noise
    injected into every forward pass of the loss, drawn anew per minibatch and per weight with
    the per-weight standard deviation of the differential-pair conductance error (small
    weights err by the G_min devices' error, large ones proportionally more). The relative
    conductance error is *measured* from the device model (:func:`measure_weight_sigma`: a fit
    of :meth:`MemristiveMLP.effective_weights` against the ideal weights), plus the read noise,
    so the noise the network learns to tolerate is the error the programmed crossbar will
    have (Joshi et al., "Accurate deep neural network
    inference using computational phase-change memory", Nat. Commun. 11, 2473 (2020)).
    With stuck-at rates in :attr:`NoiseModel.hardware` it also injects faults: every
    minibatch sees a freshly drawn faulty chip, each weight the value its pair then represents
    (:func:`stuck_pair_weights`, fault-aware or naive programming), and the minibatch's TD
    target values s′ through that same chip, so the loss fits the chip's own Bellman equation
    Q_c(s, a) = r + γ·Q_c⁻(s′, a*) (:class:`HardwareAwareAgent`).
(c) **In situ** — :class:`InSituAgent` keeps every weight of the (small) Q-network as a
    differential pair of simulated memristors (:class:`accel.device.DeviceArray`); each
    gradient step updates a high-precision digital copy of the weights (Adam), then
    :func:`accel.programming.write_verify` pulses the devices that are out of tolerance toward
    it, and the network computes with what the devices hold, k·(G⁺ − G⁻) — the
    mixed-precision scheme of Nandakumar et al., "Mixed-precision deep learning based on
    computational memory", Front. Neurosci. 14:406 (2020). Pulses, programming energy and time
    are counted in :attr:`InSituAgent.programming`. Cost: one verify read of every device per
    update plus the pulses of those out of tolerance (Adam moves every weight a little, so
    thousands of the 10,828 devices of a 331→16→6 network are pulsed per update); measured on
    a loaded 2-core machine (``benchmarks/bench_learning.py``) about 0.1 s per update, i.e. some
    fifty times slower than a software update — use it on small networks and short runs.

Defaults of the hardware (:class:`MDQNHardware`) are ours, chosen as typical of programmed
oxide RRAM arrays and named with their sources.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from accel.crossbar import TileConfig
from accel.device import DeviceArray, DeviceParams, Variation
from accel.ledger import Ledger
from accel.mapping import MappingConfig, map_weights, weights_from_conductances
from accel.network import MemristiveMLP
from accel.programming import WriteVerifyConfig, write_verify
from nav.agents import DQNAgent, DQNConfig, evaluate
from nav.agents.dqn import QFunction, clip_gradients


@dataclass(frozen=True)
class MDQNHardware:
    """The non-idealities the M-DQN network is programmed with (ex situ) or trained for.

    Attributes
    ----------
    g_sigma_d2d : float
        Relative programming error σ of each device's conductance [-]. Default 0.03: ours, the
        order of the residual spread after write-verify reported for HfO2 RRAM (Wan et al.,
        "A compute-in-memory chip based on resistive random-access memory", Nature 608, 2022).
    read_sigma_c2c : float
        Relative read noise σ per read and cell [-]. Default 0.01: ours, same source's order.
    stuck_on_rate, stuck_off_rate : float
        Fractions of devices stuck at 1/Ron or 1/Roff [-]. Default 0. Chen et al., "RRAM
        defect modeling and failure analysis based on march test and a novel squeeze-search
        scheme", IEEE Trans. Computers 64(1), 2015, measured 9.04 % and 1.75 % on a 4 Mb chip.
    fault_aware : bool
        Program each differential pair knowing which of its devices are stuck, the healthy
        partner restoring ΔG where it can (:class:`accel.crossbar.CrossbarConfig`'s
        ``fault_aware``; default False).
    dac_bits, adc_bits : int or None
        Converter resolutions [bits]. Default 8 (the accelerator's default tiles).
    seed : int
        Seed of the programming and read-noise draws [-].
    """

    g_sigma_d2d: float = 0.03
    read_sigma_c2c: float = 0.01
    stuck_on_rate: float = 0.0
    stuck_off_rate: float = 0.0
    fault_aware: bool = False
    dac_bits: int | None = 8
    adc_bits: int | None = 8
    seed: int = 0

    def tile_config(self) -> TileConfig:
        """The :class:`~accel.crossbar.TileConfig` of these settings."""
        base = TileConfig()
        config = replace(
            base,
            dac=replace(base.dac, dac_bits=self.dac_bits),
            adc=replace(base.adc, adc_bits=self.adc_bits),
        )
        return config.with_crossbar(
            g_sigma_d2d=self.g_sigma_d2d,
            read_sigma_c2c=self.read_sigma_c2c,
            stuck_on_rate=self.stuck_on_rate,
            stuck_off_rate=self.stuck_off_rate,
            fault_aware=self.fault_aware,
        )


# ============================================================================ (a) ex situ
def program_agent(
    agent: DQNAgent, hardware: MDQNHardware | TileConfig | None = None
) -> MemristiveMLP:
    """Program ``agent``'s online network onto memristive tiles.

    ``hardware`` is an :class:`MDQNHardware` (default) or a full
    :class:`~accel.crossbar.TileConfig` (seeded 0).
    """
    hw = hardware if hardware is not None else MDQNHardware()
    if isinstance(hw, MDQNHardware):
        return MemristiveMLP(agent.online, hw.tile_config(), seed=hw.seed)
    if isinstance(hw, TileConfig):
        return MemristiveMLP(agent.online, hw, seed=0)
    raise ValueError(f"hardware must be an MDQNHardware or a TileConfig, got {type(hw).__name__}")


class MemristiveQ:
    """Act-time Q function on the accelerator: ``agent.q_function = MemristiveQ(net)``.

    Each call runs :meth:`MemristiveMLP.forward` and adds the call's ledger to :attr:`ledger`
    (inference only; programming stays in ``net.ledger``).

    Examples
    --------
    >>> agent = DQNAgent(4, 3, DQNConfig(hidden=(8,)), seed=0)
    >>> q = MemristiveQ(program_agent(agent, MDQNHardware(g_sigma_d2d=0, read_sigma_c2c=0,
    ...                                                    dac_bits=None, adc_bits=None)))
    >>> agent.q_function = q
    >>> bool(np.allclose(agent.q_values([0.1, 0.2, 0.3, 0.4]),
    ...                  agent.network_q([0.1, 0.2, 0.3, 0.4]), atol=1e-5))
    True
    >>> q.ledger.n_inferences, q.energy_per_inference_j() > 0
    (1, True)
    """

    def __init__(self, net: MemristiveMLP) -> None:
        if not isinstance(net, MemristiveMLP):
            raise ValueError(f"net must be a MemristiveMLP, got {type(net).__name__}")
        self.net = net
        self.ledger = Ledger()

    def __call__(self, obs: Any) -> np.ndarray:
        """Q values of one observation (n_actions,) or a batch (B, n_actions)."""
        q, bill = self.net.forward(np.asarray(obs, dtype=float))
        self.ledger.merge(bill)
        return np.asarray(q)

    def energy_per_inference_j(self) -> float:
        """Mean inference energy per call so far [J] (raises if none)."""
        return self.ledger.per_inference()["total"]["energy_j"]

    def latency_per_inference_s(self) -> float:
        """Mean critical-path latency per inference so far [s] (raises if none)."""
        return self.ledger.per_inference()["total"]["latency_s"]


def ex_situ_evaluation(
    agent: DQNAgent,
    env: Any,
    episodes: int,
    seed: int,
    hardware: MDQNHardware | TileConfig | None = None,
) -> dict[str, Any]:
    """Greedy episodes acting through the programmed network; the agent's hook is restored.

    Returns success rate, mean path length of successful episodes (None if none), inference
    energy [J] and latency [s] per step (one inference per step), the programming energy [J],
    and the relative weight error of the programmed network.
    """
    net = program_agent(agent, hardware)
    q = MemristiveQ(net)
    previous = agent.q_function
    agent.q_function = q
    try:
        runs = evaluate(env, agent, episodes, seed=seed)
    finally:
        agent.q_function = previous
    wins = [r.length for r in runs if r.info.get("events", {}).get("goal", False)]
    return {
        "success": len(wins) / len(runs),
        "path_length": float(np.mean(wins)) if wins else None,
        "steps": int(sum(r.length for r in runs)),
        "energy_per_step_j": q.energy_per_inference_j(),
        "latency_per_step_s": q.latency_per_inference_s(),
        "programming_energy_j": float(net.ledger.energy_j.get("programming", 0.0)),
        "weight_rel_error": weight_rel_errors(agent, net),
    }


def weight_rel_errors(agent: DQNAgent, net: MemristiveMLP) -> list[float]:
    """Per layer, std(W_eff − W)/max|W| of the programmed network against the trained one."""
    out = []
    for (w, _), (w_eff, _) in zip(agent.linear_layers(), net.effective_weights(), strict=True):
        scale = float(np.max(np.abs(w))) or 1.0
        out.append(float(np.std(w_eff - w) / scale))
    return out


# ============================================================================ (b) hardware-aware
def _offset(w_abs_max: float, mapping: MappingConfig) -> float:
    """a = k·G_min = w_abs_max·G_min/(G_max − G_min): the weight of a device at G_min [-]."""
    return w_abs_max * mapping.g_min_s / (mapping.g_max_s - mapping.g_min_s)


def weight_error_scale(w: torch.Tensor, mapping: MappingConfig) -> torch.Tensor:
    """√((a + |w|)² + a²) per weight: the std of k·(δG⁺ − δG⁻) per unit of relative
    conductance error, for the differential-pair map of :func:`accel.mapping.map_weights`
    (G⁺ = G_min + max(w, 0)/k, G⁻ = G_min + max(−w, 0)/k, k = max|W|/(G_max − G_min))."""
    w_abs = w.detach().abs()
    a = _offset(float(w_abs.max()) or 1.0, mapping)
    return torch.sqrt((a + w_abs) ** 2 + a**2)


def measure_weight_sigma(
    model: nn.Sequential, hardware: MDQNHardware | None = None, repeats: int = 3
) -> float:
    """The relative conductance error σ_G that the device model's programmed weights show [-].

    Fitted from :meth:`MemristiveMLP.effective_weights` against the ideal weights, pooled over
    ``repeats`` programmings (seeds ``hardware.seed + r``) and all Linear layers:

    σ_G² = Σ (W_eff − W)² / Σ ((a + |W|)² + a²)

    (:func:`weight_error_scale`); for ideal programming with ``g_sigma_d2d`` it recovers that
    value, with write-verify it measures what the scheme leaves.
    """
    hw = hardware if hardware is not None else MDQNHardware()
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    err, scale = 0.0, 0.0
    mapping = hw.tile_config().mapping
    for r in range(repeats):
        net = MemristiveMLP(model, replace(hw, seed=hw.seed + r).tile_config(), seed=hw.seed + r)
        for (w, _), (w_eff, _) in zip(net.trained_weights, net.effective_weights(), strict=True):
            err += float(np.sum((w_eff - w) ** 2))
            scale += float(torch.sum(weight_error_scale(torch.as_tensor(w), mapping) ** 2))
    return float(np.sqrt(err / scale))


#: Device states of :func:`stuck_pair_weights`' masks: healthy, stuck at 1/Ron, stuck at 1/Roff.
HEALTHY, STUCK_ON, STUCK_OFF = 0, 1, 2


def draw_stuck(
    shape: tuple[int, ...], stuck_on_rate: float, stuck_off_rate: float, generator: torch.Generator
) -> torch.Tensor:
    """Stuck-at states of independent devices: :data:`STUCK_ON` with probability
    ``stuck_on_rate``, :data:`STUCK_OFF` with ``stuck_off_rate``, else :data:`HEALTHY`.

    One uniform draw u per device from ``generator`` (u < r_on: on; r_on <= u < r_on + r_off:
    off), the rule of :class:`accel.crossbar.CrossbarConfig`'s faults. Returns an int8 tensor
    of ``shape``.
    """
    u = torch.rand(shape, generator=generator, dtype=torch.float64)
    state = torch.zeros(shape, dtype=torch.int8)
    state[u < stuck_on_rate] = STUCK_ON
    state[(u >= stuck_on_rate) & (u < stuck_on_rate + stuck_off_rate)] = STUCK_OFF
    return state


def stuck_pair_weights(
    w: torch.Tensor,
    state_pos: torch.Tensor,
    state_neg: torch.Tensor,
    mapping: MappingConfig,
    *,
    fault_aware: bool = True,
) -> torch.Tensor:
    """The weights differential pairs with stuck devices represent, differentiable in ``w``.

    In units of the layer's range, u = w/W with W = ``mapping.w_abs_max`` or max|w| (one per
    layer, as :func:`accel.mapping.map_weights` chooses k = W/(G_max − G_min)), a device's
    normalised conductance is g = (G − G_min)/(G_max − G_min): targets g⁺ = clip(u, 0, 1),
    g⁻ = clip(−u, 0, 1); a device stuck at 1/Ron holds g = 1, one stuck at 1/Roff g = 0, and
    the pair represents W·(g⁺ − g⁻). With ``fault_aware`` the healthy partner of a single
    stuck device is programmed to restore the difference, clipped to its range
    (:class:`accel.crossbar.CrossbarConfig`'s ``fault_aware``): g⁻ = clip(g⁺_stuck − u, 0, 1)
    or g⁺ = clip(g⁻_stuck + u, 0, 1). The nine cases (+ device, − device):

    ============ ========== ========== ==========
    (+, −)       healthy    on         off
    ============ ========== ========== ==========
    healthy      w          min(w, 0)  max(w, 0)
    on           max(w, 0)  0          W
    off          min(w, 0)  −W         0
    ============ ========== ========== ==========

    (fault-aware; for |w| <= W). Without ``fault_aware`` the partner keeps its own target
    (e.g. stuck-on +, w >= 0: W; w < 0: W − |w|). The nominal G_min, G_max are used: the
    devices' own Ron/Roff spread is the Gaussian part of :class:`HardwareAwareAgent`'s noise.

    Parameters
    ----------
    w : torch.Tensor, shape (n_out, n_in + 1)
        A layer's weights (the bias as its last column, as the tiles store it) [-].
    state_pos, state_neg : torch.Tensor of int, shape of ``w``
        :data:`HEALTHY`, :data:`STUCK_ON` or :data:`STUCK_OFF` of each G⁺ and G⁻ device.
    mapping : accel.mapping.MappingConfig
        The weight map (only ``w_abs_max`` is used; G_min and G_max cancel).

    Returns
    -------
    torch.Tensor, shape of ``w``
        The effective weights; healthy pairs return ``w`` itself (bit for bit), the gradient is
        that of the expression above (1 where a weight is represented, 0 where it is fixed).
    """
    w_abs = mapping.w_abs_max or float(w.detach().abs().max()) or 1.0
    u = w / w_abs
    one, zero = torch.ones((), dtype=w.dtype), torch.zeros((), dtype=w.dtype)
    on_p, off_p = state_pos == STUCK_ON, state_pos == STUCK_OFF
    on_n, off_n = state_neg == STUCK_ON, state_neg == STUCK_OFF
    g_pos = torch.where(on_p, one, torch.where(off_p, zero, u.clamp(0.0, 1.0)))
    g_neg = torch.where(on_n, one, torch.where(off_n, zero, (-u).clamp(0.0, 1.0)))
    stuck_p, stuck_n = on_p | off_p, on_n | off_n
    if fault_aware:
        g_neg = torch.where(stuck_p & ~stuck_n, (g_pos - u).clamp(0.0, 1.0), g_neg)
        g_pos = torch.where(stuck_n & ~stuck_p, (g_neg + u).clamp(0.0, 1.0), g_pos)
    return torch.where(stuck_p | stuck_n, w_abs * (g_pos - g_neg), w)


@dataclass(frozen=True)
class NoiseModel:
    """Weight noise and stuck-at faults of hardware-aware training.

    Attributes
    ----------
    weight_sigma : float or None
        Relative conductance error σ_G of programming [-]; ``None`` (default) measures it from
        ``hardware`` (without its stuck-at faults) on the agent's initial network
        (:func:`measure_weight_sigma`).
    hardware : MDQNHardware
        The device model whose error statistics are matched; its ``read_sigma_c2c`` is added
        in quadrature (a fresh read-noise draw per forward pass). Its ``stuck_on_rate`` and
        ``stuck_off_rate`` switch on fault injection (both 0, the default: off): every
        minibatch draws a new chip, each device of each pair independently stuck at those
        rates, and the loss sees the weights the pairs then represent under
        ``hardware.fault_aware`` programming (:func:`stuck_pair_weights`).
    """

    weight_sigma: float | None = None
    hardware: MDQNHardware = field(default_factory=MDQNHardware)

    def __post_init__(self) -> None:
        if isinstance(self.hardware, dict):
            object.__setattr__(self, "hardware", MDQNHardware(**self.hardware))
        if self.weight_sigma is not None and not (
            math.isfinite(self.weight_sigma) and self.weight_sigma >= 0
        ):
            raise ValueError(f"weight_sigma must be finite and >= 0, got {self.weight_sigma}")
        self.hardware.tile_config()  # rejects bad stuck-at rates with the crossbar's message

    @property
    def injects_faults(self) -> bool:
        """Whether stuck-at faults are injected (a rate > 0)."""
        return self.hardware.stuck_on_rate > 0 or self.hardware.stuck_off_rate > 0


class HardwareAwareAgent(DQNAgent):
    """Double/plain DQN whose loss sees noisy weights (module doc, (b)).

    In every forward pass of the loss each Linear layer uses
    W̃ = F(W) + σ·√((a + |W|)² + a²)·Z, Z ~ N(0, 1) per weight (biases likewise, as the tiles
    store them), σ² = σ_G² + σ_read², a = max|W|·G_min/(G_max − G_min): the error of the
    differential-pair conductances the accelerator would hold. F is the identity, or with
    the noise model's stuck-at rates the weights of a freshly drawn faulty chip c
    (:meth:`draw_chip`, :func:`stuck_pair_weights`), one per minibatch. Acting and the stored
    weights are noise- and fault-free.

    The TD target (:meth:`bootstrap_q`) values s′ on the minibatch's chip c too:

    y = r + γ·(1 − terminated)·Q(s′, a*; F_c(θ⁻)),  a* = argmax_a′ Q(s′, a′; F_c(θ))

    (Double DQN; plain DQN: max_a′ Q(s′, a′; F_c(θ⁻))), F_c the stuck-at map of c applied to the
    target network's weights (and, for a*, the online network's), without gradient. The network
    being fitted is the chip's, so its Bellman equation must be the chip's,
    Q_c(s, a) = r + γ·Q_c(s′, a*). Valuing s′ fault-free instead, with Q_c ≈ ρ·Q for a
    chip-averaged ratio ρ < 1, makes the fixed point Q = (r + γ·Q′)/ρ, whose bootstrap factor
    γ/ρ exceeds 1 when ρ < γ: Q then grows by ≈ γ/ρ per target sync instead of converging.
    The Gaussian term is left out of the target (as it is without faults, where y is the
    plain network's): it is zero-mean per weight, so it shifts E[Q] only at second order in σ
    and cannot set up that ratio; drawing it for y would add variance to the targets, not
    change their mean to first order. Without stuck-at rates y is :class:`DQNAgent`'s,
    bit for bit. All draws come from :attr:`noise_gen`: per minibatch the chip's faults, then Z
    layer by layer.

    Attributes
    ----------
    weight_sigma : float
        σ in use [-].
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        config: DQNConfig | None = None,
        seed: int = 0,
        noise: NoiseModel | None = None,
    ) -> None:
        super().__init__(obs_dim, n_actions, config, seed)
        self.noise = noise if noise is not None else NoiseModel()
        sigma = self.noise.weight_sigma
        if sigma is None:
            fault_free = replace(
                self.noise.hardware, stuck_on_rate=0.0, stuck_off_rate=0.0, fault_aware=False
            )
            sigma = measure_weight_sigma(self.online, fault_free)
        self.weight_sigma = math.hypot(sigma, self.noise.hardware.read_sigma_c2c)
        self._mapping = self.noise.hardware.tile_config().mapping
        self.noise_gen = torch.Generator().manual_seed(seed + 0x5EED)
        self._chip: list[tuple[torch.Tensor, torch.Tensor]] | None = None

    @classmethod
    def for_env(
        cls,
        env: Any,
        config: DQNConfig | None = None,
        seed: int = 0,
        noise: NoiseModel | None = None,
    ) -> HardwareAwareAgent:
        """An agent sized for ``env``."""
        from nav.agents import env_dims

        obs_dim, n_actions = env_dims(env)
        return cls(obs_dim, n_actions, config, seed, noise)

    def torch_generators(self) -> dict[str, torch.Generator]:
        """The weight-noise generator (checkpoints save and restore it)."""
        return {"weight_noise": self.noise_gen}

    def draw_chip(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """One chip's stuck-at states, per Linear layer (G⁺ states, G⁻ states), each of shape
        (n_out, n_in + 1), drawn from :attr:`noise_gen` (:func:`draw_stuck`); empty without
        fault injection."""
        if not self.noise.injects_faults:
            return []
        hw = self.noise.hardware
        out = []
        for module in self.online:
            if isinstance(module, nn.Linear):
                shape = (2, module.out_features, module.in_features + 1)
                state = draw_stuck(shape, hw.stuck_on_rate, hw.stuck_off_rate, self.noise_gen)
                out.append((state[0], state[1]))
        return out

    @contextmanager
    def on_chip(self, chip: list[tuple[torch.Tensor, torch.Tensor]]) -> Iterator[None]:
        """Within the block, :meth:`train_q` and :meth:`bootstrap_q` use ``chip`` (stuck-at
        states as :meth:`draw_chip` returns them; ``[]``: fault-free) instead of drawing one."""
        previous, self._chip = self._chip, chip
        try:
            yield
        finally:
            self._chip = previous

    def chip_q_function(self, chip: list[tuple[torch.Tensor, torch.Tensor]]) -> QFunction:
        """A :attr:`q_function` hook acting through ``chip`` (:meth:`draw_chip`): the online
        network's Q(s, ·) with the weights of the chip's pairs plus the Gaussian term, a fresh
        Z per call (the training noise model: programming and read error lumped into one σ),
        without gradient; one observation (n_in,) or a batch (B, n_in)."""

        def q(obs: Any) -> np.ndarray:
            x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
            single = x.ndim == 1
            with torch.no_grad():
                out = self._chip_q(self.online, x[None] if single else x, chip, noisy=True)
            return (out[0] if single else out).numpy()

        return q

    def update(self) -> dict[str, float]:
        """:meth:`DQNAgent.update` on one chip: drawn once (:meth:`draw_chip`, before the
        Gaussian noise of :meth:`train_q`, as a lone :meth:`train_q` draws it), the loss's Q
        and the TD target's bootstrap term both see it (:meth:`on_chip`)."""
        with self.on_chip(self.draw_chip()):
            return super().update()

    def train_q(self, obs: torch.Tensor) -> torch.Tensor:
        """Q values with the perturbed weights W̃ and biases b̃ in every Linear layer, on the
        chip of :meth:`on_chip`, else a new chip per call when faults are injected."""
        chip = self._chip if self._chip is not None else self.draw_chip()
        return self._chip_q(self.online, obs, chip, noisy=True)

    def bootstrap_q(self, net: nn.Sequential, next_obs: np.ndarray) -> np.ndarray:
        """Q(s′, ·) of ``net`` for the TD target: on the chip of :meth:`on_chip` when it has
        faults (``net``'s weights through :func:`stuck_pair_weights` with that chip's states,
        without Gaussian noise, no gradient), else fault-free (:meth:`DQNAgent.bootstrap_q`)."""
        if not self._chip:
            return super().bootstrap_q(net, next_obs)
        with torch.no_grad():
            return self._chip_q(net, torch.from_numpy(next_obs), self._chip, noisy=False).numpy()

    def _chip_q(
        self,
        net: nn.Sequential,
        obs: torch.Tensor,
        chip: list[tuple[torch.Tensor, torch.Tensor]],
        *,
        noisy: bool,
    ) -> torch.Tensor:
        """``net``'s Q values with each Linear layer's weights (bias as the last column) those
        of ``chip``'s pairs (:func:`stuck_pair_weights`; ``[]``: as trained), plus with
        ``noisy`` the Gaussian term σ·√((a + |W|)² + a²)·Z drawn from :attr:`noise_gen`."""
        layers = iter(chip)
        fault_aware = self.noise.hardware.fault_aware
        h = obs
        for module in net:
            if isinstance(module, nn.Linear):
                w: torch.Tensor = module.weight
                b: torch.Tensor = module.bias
                both = torch.cat([w.detach(), b.detach()[:, None]], dim=1)
                states = next(layers, None)
                if states is not None:
                    eff = stuck_pair_weights(
                        torch.cat([w, b[:, None]], dim=1),
                        *states,
                        self._mapping,
                        fault_aware=fault_aware,
                    )
                    w, b = eff[:, :-1], eff[:, -1]
                if noisy:
                    scale = self.weight_sigma * weight_error_scale(both, self._mapping)
                    z = torch.randn(both.shape, generator=self.noise_gen)
                    noise = scale * z
                    w, b = w + noise[:, :-1], b + noise[:, -1]
                h = F.linear(h, w, b)
            else:
                h = module(h)
        return h


# ============================================================================ (c) in situ
@dataclass
class ProgrammingCost:
    """Cumulative cost of in-situ updates."""

    updates: int = 0
    pulses: int = 0
    devices_pulsed: int = 0
    energy_j: float = 0.0
    time_s: float = 0.0  # serial programming time, sum over updates of the slowest device [s]


class InSituAgent(DQNAgent):
    """DQN whose weights live in simulated memristor pairs, updated by pulses (module doc, (c)).

    Parameters
    ----------
    w_headroom : float
        The weight magnitude mapped to G_max is ``w_headroom`` × the initial max |W| of each
        layer [-] (fixed for the run, so earlier programming stays valid). Ours: 2.
    variation : accel.device.Variation
        Device-to-device spread of the arrays, and ``mu_v_c2c`` of each pulse.
    write_verify_config : accel.programming.WriteVerifyConfig
        The write-verify scheme of each update (default its defaults, 2 % tolerance).
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        config: DQNConfig | None = None,
        seed: int = 0,
        *,
        w_headroom: float = 2.0,
        variation: Variation | None = None,
        write_verify_config: WriteVerifyConfig | None = None,
        device: DeviceParams | None = None,
    ) -> None:
        super().__init__(obs_dim, n_actions, config, seed)
        if not (math.isfinite(w_headroom) and w_headroom >= 1.0):
            raise ValueError(f"w_headroom must be finite and >= 1, got {w_headroom}")
        self.device_params = device if device is not None else DeviceParams()
        self.variation = variation if variation is not None else Variation()
        self.wv_config = write_verify_config or WriteVerifyConfig()
        self.device_rng = np.random.default_rng(np.random.SeedSequence([seed, 0xC0FFEE]))
        self.programming = ProgrammingCost()
        self._linears = [m for m in self.online if isinstance(m, nn.Linear)]
        self._arrays: list[dict[str, Any]] = []
        for m in self._linears:
            n = 2 * (m.weight.numel() + m.bias.numel())
            devices = DeviceArray.sample(
                self.device_params, n, variation=self.variation, rng=self.device_rng
            )
            w_abs = float(m.weight.detach().abs().max()) * w_headroom
            self._arrays.append(
                {
                    "devices": devices,
                    "x": devices.x0.copy(),
                    "mapping": MappingConfig(
                        self.device_params.g_min_s, self.device_params.g_max_s, w_abs_max=w_abs
                    ),
                }
            )
        self._shadow = [p.detach().clone() for p in self.online.parameters()]
        self._program_all()
        self.sync_target()

    def _flat_params(self, m: nn.Linear, source: list[torch.Tensor], k: int) -> np.ndarray:
        w, b = source[2 * k], source[2 * k + 1]
        return np.concatenate([w.numpy().ravel(), b.numpy().ravel()]).astype(float)

    def _program_all(self) -> None:
        """Pulse every out-of-tolerance device toward the shadow weights; load what they hold."""
        slowest = 0.0
        for k, (m, arr) in enumerate(zip(self._linears, self._arrays, strict=True)):
            target = self._flat_params(m, self._shadow, k)
            mapping = map_weights(target, arr["mapping"])
            g_target = np.concatenate([mapping.g_pos, mapping.g_neg])
            result = write_verify(
                arr["devices"],
                g_target,
                self.wv_config,
                self.device_rng,
                x_start=arr["x"],
                mu_v_c2c=self.variation.mu_v_c2c,
            )
            arr["x"] = result.x
            n = target.size
            held = weights_from_conductances(result.g_s[:n], result.g_s[n:], mapping.k_s_inv)
            nw = m.weight.numel()
            with torch.no_grad():
                m.weight.copy_(torch.as_tensor(held[:nw].reshape(m.weight.shape)))
                m.bias.copy_(torch.as_tensor(held[nw:]))
            self.programming.pulses += int(result.pulses.sum())
            self.programming.devices_pulsed += int(np.count_nonzero(result.pulses))
            self.programming.energy_j += float(result.energy_j.sum() + result.energy_read_j.sum())
            slowest = max(slowest, float(result.time_s.max()))
        self.programming.time_s += slowest

    def apply_gradients(self) -> float:
        """Adam step on the digital shadow weights, then program the devices toward them."""
        params = list(self.online.parameters())
        device_values = [p.detach().clone() for p in params]
        norm = clip_gradients(params, self.config.max_grad_norm)
        with torch.no_grad():
            for p, s in zip(params, self._shadow, strict=True):
                p.copy_(s)
        self.optimizer.step()
        with torch.no_grad():
            for p, s, d in zip(params, self._shadow, device_values, strict=True):
                s.copy_(p)
                p.copy_(d)
        self._program_all()
        self.programming.updates += 1
        return norm

    def device_weights(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The (weight, bias) the devices hold, per layer (what the network computes with)."""
        return self.linear_layers()

    def shadow_weights(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The digital high-precision (weight, bias) per layer."""
        s = self._shadow
        return [(s[2 * k].numpy().copy(), s[2 * k + 1].numpy().copy()) for k in range(len(s) // 2)]
