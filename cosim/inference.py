"""The Q-network on the scenario's hardware: memristive tiles or a digital platform.

Both engines answer the same question each control step — the Q values of one observation —
and both report the memristive and the digital figures side by side, each *modelled*:

* ``memristive``: :class:`accel.network.MemristiveMLP` built from the policy's network with the
  scenario's non-idealities; energy and latency are the ledger's for that inference.
* ``digital``: the policy's network at the precision of the scenario's digital platform
  (``accelerator.digital_platform``, :data:`accel.digital.PLATFORMS`): float32, or int8 with
  symmetric per-layer weight and per-sample activation quantisation (round to nearest, 127
  levels per sign) for an int8 platform; energy and latency are the platform model's
  (:func:`accel.digital.digital_baseline`).

The digital platform's modelled energy and latency per inference are recorded in both modes.
Host wall time (the simulator's own cost) is measured by the master and reported apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from accel.crossbar import CrossbarConfig, TileConfig
from accel.device import Variation
from accel.digital import digital_baseline, get_platform
from accel.ledger import Ledger
from accel.network import MemristiveMLP
from accel.peripherals import ADCConfig, DACConfig
from accel.repair import RepairConfig, RepairResult, repair
from cosim.scenario import AcceleratorSection


@dataclass(frozen=True)
class StepInference:
    """One inference: Q values, and what it cost."""

    q: np.ndarray
    """Q values, shape (n_actions,)."""
    energy_j: float
    """Energy on the scenario's hardware [J] (memristive ledger, or modelled digital)."""
    latency_s: float
    """Modelled latency on the scenario's hardware [s] (tiles' critical path, or the digital
    platform's)."""
    digital_energy_j: float
    """Modelled energy of the same inference on the digital platform [J]."""
    digital_latency_s: float
    """Modelled latency of the same inference on the digital platform [s]."""


def tile_config(section: AcceleratorSection) -> TileConfig:
    """The accelerator's :class:`TileConfig` from a scenario's ``[accelerator]`` table."""
    write_verify = section.programming == "write_verify"
    spread = section.d2d
    crossbar = CrossbarConfig(
        rows=section.tile_rows,
        cols=section.tile_cols,
        programming=section.programming,
        variation=Variation(
            r_on_d2d=spread,
            r_off_d2d=spread,
            x0_d2d=spread,
            v_th_d2d=spread,
            mu_v_d2d=spread,
            mu_v_c2c=section.c2c,
        )
        if write_verify
        else Variation(),
        g_sigma_d2d=0.0 if write_verify else spread,
        read_sigma_c2c=section.read_noise,
        stuck_on_rate=section.stuck_on_rate,
        stuck_off_rate=section.stuck_off_rate,
        fault_aware=section.fault_aware,
        r_line_ohm=section.r_line_ohm,
        ir_drop=section.ir_drop,
    )
    return TileConfig(
        crossbar=crossbar,
        dac=DACConfig(dac_bits=section.dac_bits, dac_scheme=section.dac_scheme),
        adc=ADCConfig(adc_bits=section.adc_bits, adc_range=section.adc_range),
    )


def int8_quantised(network: Any) -> list[tuple[Any, Any]]:
    """Per Linear layer of ``network``, the (weight, bias) rounded to int8 levels.

    Symmetric per-layer scale s = max|W|/127, W_q = s·round(W/s); the bias is kept at the
    accumulator's precision (int32 in an int8 MAC array), so it is not rounded.
    """
    import torch

    layers = []
    for module in network:
        if isinstance(module, torch.nn.Linear):
            w = module.weight.detach()
            scale = float(w.abs().max()) / 127 or 1.0
            bias = None if module.bias is None else module.bias.detach()
            layers.append((torch.round(w / scale) * scale, bias))
    return layers


def int8_forward(layers: list[tuple[Any, Any]], x: Any) -> Any:
    """Forward pass with every layer input rounded to int8 levels (per-sample symmetric
    scale max|x|/127), ReLU between layers, the last layer linear."""
    import torch

    h = x
    for k, (w, b) in enumerate(layers):
        scale = h.abs().amax(dim=-1, keepdim=True).clamp_min(1e-30) / 127
        h = torch.nn.functional.linear(torch.round(h / scale) * scale, w, b)
        if k + 1 < len(layers):
            h = torch.relu(h)
    return h


class QEngine:
    """Q values of observations on the scenario's hardware.

    Parameters
    ----------
    network : torch.nn.Sequential
        The trained Linear/ReLU Q-network.
    section : AcceleratorSection
        The scenario's ``[accelerator]`` table.
    seed : int
        Seed of the accelerator's randomness (programming, faults, read noise): one seed is
        one chip instance.
    calibration : ndarray, shape (N, n_in), optional
        Representative observations that set the ADC ranges
        (:meth:`accel.network.MemristiveMLP.calibrate_adc`, with
        ``adc_range = "percentile"``); without them the worst-case range is used.
    repair_observations : ndarray, shape (M, n_in), optional
        Observations the on-chip repair fits (:func:`accel.repair.repair`), needed when
        ``section.repair`` is not ``"none"``. The repair runs after programming and before
        the ADC calibration (which then sees the repaired chip).

    Attributes
    ----------
    repair_result : accel.repair.RepairResult or None
        What the repair did (``None`` without one).
    """

    def __init__(
        self,
        network: Any,
        section: AcceleratorSection,
        seed: int,
        calibration: np.ndarray | None = None,
        repair_observations: np.ndarray | None = None,
    ) -> None:
        import torch

        self.mode = section.mode
        self.network = network.eval()
        config = tile_config(section)
        self.platform = get_platform(section.digital_platform)
        sizes = [m.in_features for m in network if isinstance(m, torch.nn.Linear)]
        sizes.append(network[-1].out_features)
        self.digital = digital_baseline(sizes, self.platform, buffer=config.digital)
        # The chip is programmed only when it flies: a digital run has an empty ledger.
        self.mlp = MemristiveMLP(network, config, seed=seed) if self.mode == "memristive" else None
        self._ledger = self.mlp.ledger if self.mlp is not None else Ledger()
        self.repair_result: RepairResult | None = None
        if self.mlp is not None and section.repair != "none":
            if repair_observations is None:
                raise ValueError("accelerator.repair needs repair_observations")
            config = RepairConfig(
                steps=section.repair_steps, rounds=section.repair_rounds, lr=section.repair_lr
            )
            self.repair_result = repair(self.mlp, repair_observations, config, seed=seed)
        if self.mlp is not None and calibration is not None and section.adc_range == "percentile":
            self.mlp.calibrate_adc(calibration)
        self._int8 = int8_quantised(network) if self.platform.precision == "int8" else None
        self._torch = torch

    @property
    def ledger(self) -> Any:
        """The memristive ledger: programming plus every memristive inference so far (empty
        for a digital run)."""
        return self._ledger

    def infer(self, obs: np.ndarray) -> StepInference:
        """Q values of one observation, shape (n_in,)."""
        digital_j = float(self.digital.energy_j["total"])
        digital_s = float(self.digital.latency_s["total"])
        if self.mlp is not None:
            q, bill = self.mlp.forward(np.asarray(obs, dtype=float))
            return StepInference(
                np.asarray(q, dtype=float),
                bill.inference_energy_j,
                bill.inference_time_s,
                digital_j,
                digital_s,
            )
        torch = self._torch
        with torch.no_grad():
            x = torch.as_tensor(obs, dtype=torch.float32)[None]
            q = self.network(x) if self._int8 is None else int8_forward(self._int8, x)
        return StepInference(q[0].numpy().astype(float), digital_j, digital_s, digital_j, digital_s)
