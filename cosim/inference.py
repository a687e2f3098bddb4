"""The Q-network on the scenario's hardware: memristive tiles or a digital platform.

Both engines answer the same question each control step — the Q values of one observation —
and both report the memristive and the digital figures side by side, each *modelled*:

* ``memristive``: :class:`accel.network.MemristiveMLP` built from the policy's network with the
  scenario's non-idealities; energy and latency are the ledger's for that inference.
* ``digital``: the policy's network at the precision of the scenario's digital platform
  (``accelerator.digital_platform``, :data:`accel.digital.PLATFORMS`): float32, or, for an
  int8 platform, a full-integer TensorFlow Lite int8 deployment (:func:`int8_quantised`:
  symmetric per-channel int8 weights, asymmetric per-tensor int8 activations calibrated
  offline on representative observations, int32 bias and accumulation, requantisation per
  layer); energy and latency are the platform model's (:func:`accel.digital.digital_baseline`).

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
from accel.mapping import MappingConfig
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
        spare_cols=section.spare_cols,
        r_line_ohm=section.r_line_ohm,
        ir_drop=section.ir_drop,
        ir_compensation_passes=section.ir_compensation_passes,
    )
    full = MappingConfig()
    return TileConfig(
        crossbar=crossbar,
        mapping=MappingConfig(
            g_max_s=full.g_min_s + section.weight_span * (full.g_max_s - full.g_min_s)
        ),
        dac=DACConfig(dac_bits=section.dac_bits, dac_scheme=section.dac_scheme),
        adc=ADCConfig(adc_bits=section.adc_bits, adc_range=section.adc_range),
    )


#: int8 code range of an activation (asymmetric, with a zero point) and of a weight
#: (symmetric, zero point 0): the TensorFlow Lite 8-bit quantisation specification [1].
INT8_ACT = (-128, 127)
INT8_WEIGHT = 127


@dataclass(frozen=True)
class Int8Layer:
    """One fully connected layer of a full-integer int8 network (TFLite int8 specification).

    A real value r is an int8 code q as r = s·(q − z) [1]. The layer maps input codes q_x to
    output codes q_y as

        acc[c] = Σ_j q_w[c, j]·(q_x[j] − z_x) + q_b[c]          (int32 accumulate)
        q_y[c] = clip(round(s_x·s_w[c]/s_y · acc[c]) + z_y, lo, 127)

    with lo = z_y when the ReLU that follows is fused (a clamp at real 0), else −128.
    """

    weight_q: np.ndarray
    """int8 weight codes, shape (n_out, n_in), in [−127, 127]."""
    weight_scale: np.ndarray
    """Weight scales s_w, shape (n_out,) (one per output channel, or one value repeated)."""
    bias_q: np.ndarray
    """int32 bias codes round(b/(s_x·s_w)), shape (n_out,)."""
    in_scale: float
    """Input scale s_x."""
    in_zero: int
    """Input zero point z_x."""
    out_scale: float
    """Output scale s_y."""
    out_zero: int
    """Output zero point z_y."""
    relu: bool
    """A ReLU is fused into the output clamp."""


def _round_half_away(x: np.ndarray) -> np.ndarray:
    """Round to nearest, ties away from zero (TFLite's reference rounding)."""
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def _activation_params(values: np.ndarray) -> tuple[float, int]:
    """Per-tensor asymmetric int8 (scale, zero point) of a calibrated tensor.

    The range [min(x, 0), max(x, 0)] over the calibration set (it must hold real 0 exactly
    [1]) is spread over the 255 steps of [−128, 127]: s = (max − min)/255,
    z = round(−128 − min/s).
    """
    lo, hi = min(float(values.min()), 0.0), max(float(values.max()), 0.0)
    scale = (hi - lo) / 255 or 1.0
    return scale, int(_round_half_away(np.asarray(INT8_ACT[0] - lo / scale)))


def _quantise(x: np.ndarray, scale: float, zero: int, lo: int = INT8_ACT[0]) -> np.ndarray:
    """int8 codes clip(round(x/s) + z, lo, 127) of real values x."""
    return np.clip(_round_half_away(x / scale) + zero, lo, INT8_ACT[1]).astype(np.int64)


def int8_quantised(
    network: Any, calibration: np.ndarray, *, per_channel: bool = True
) -> list[Int8Layer]:
    """Post-training full-integer int8 quantisation of a Linear/ReLU ``network``.

    What a TensorFlow Lite int8 deployment on an Ethos-U class NPU holds [1]_ [2]_ [3]_:

    * weights: int8, symmetric (zero point 0), codes in [−127, 127]; per output channel
      (per-axis, s_w[c] = max_j |W[c, j]|/127) by default, or one scale per tensor
      (``per_channel=False``, s_w = max|W|/127);
    * activations (the observation, every hidden layer, the Q values): int8, asymmetric, one
      (scale, zero point) per tensor, calibrated offline from the min/max of the tensor over
      ``calibration``, representative inputs (the converter's representative dataset [2]);
    * bias: int32 at scale s_x·s_w[c], zero point 0;
    * ReLU fused into the requantisation clamp; the Q values leave the NPU as int8 codes and
      are dequantised (s_y·(q_y − z_y)).

    Parameters
    ----------
    network : torch.nn.Sequential
        Linear layers with a ReLU between each two.
    calibration : ndarray, shape (N, n_in)
        Representative observations that set the activation ranges.
    per_channel : bool
        Per-output-channel weight scales (``True``) or one per tensor.

    Returns
    -------
    list of Int8Layer
        One per Linear layer, in order.

    References
    ----------
    .. [1] TensorFlow Lite 8-bit quantization specification,
       https://www.tensorflow.org/lite/performance/quantization_spec (per-axis or per-tensor
       int8 weights in [−127, 127] with zero point 0; per-tensor int8 activations in
       [−128, 127] with a zero point; int32 bias at scale s_x·s_w, zero point 0).
    .. [2] TensorFlow Lite post-training quantization, full integer quantization: the
       (min, max) of every activation tensor calibrated on a representative dataset of
       ~100–500 samples, https://www.tensorflow.org/lite/performance/post_training_quantization
    .. [3] ExecuTorch Arm Ethos-U backend, quantization: 8-bit symmetric weights with 8-bit
       asymmetric activations, https://docs.pytorch.org/executorch/stable/backends/arm-ethos-u
    """
    import torch

    x = np.asarray(calibration, dtype=np.float64)
    if x.ndim != 2 or len(x) == 0:
        raise ValueError("calibration: needs a non-empty array of shape (N, n_in)")
    linears = [m for m in network if isinstance(m, torch.nn.Linear)]
    in_scale, in_zero = _activation_params(x)
    layers = []
    for k, module in enumerate(linears):
        w = module.weight.detach().double().numpy()
        b = np.zeros(len(w)) if module.bias is None else module.bias.detach().double().numpy()
        peak = np.abs(w).max(axis=1) if per_channel else np.full(len(w), np.abs(w).max())
        w_scale = np.where(peak > 0, peak, 1.0) / INT8_WEIGHT
        relu = k + 1 < len(linears)
        x = x @ w.T + b
        if relu:
            x = np.maximum(x, 0.0)
        out_scale, out_zero = _activation_params(x)
        layers.append(
            Int8Layer(
                weight_q=np.clip(_round_half_away(w / w_scale[:, None]), -127, 127).astype(np.int8),
                weight_scale=w_scale,
                bias_q=_round_half_away(b / (in_scale * w_scale)).astype(np.int32),
                in_scale=in_scale,
                in_zero=in_zero,
                out_scale=out_scale,
                out_zero=out_zero,
                relu=relu,
            )
        )
        in_scale, in_zero = out_scale, out_zero
    return layers


def int8_forward(layers: list[Int8Layer], x: np.ndarray) -> np.ndarray:
    """Q values of observations ``x``, shape (..., n_in), through the int8 ``layers``.

    The observation is quantised with the first layer's input (scale, zero point), every
    layer accumulates in integers and requantises its output (:class:`Int8Layer`), and the
    last layer's int8 codes are dequantised. The requantisation multiplier s_x·s_w/s_y is
    applied in float64 (TFLite applies it as a 32-bit fixed-point mantissa and shift [1]:
    a relative difference below 2^-31, at most a rounding tie apart).

    Returns
    -------
    ndarray, shape (..., n_out)
        Dequantised Q values (multiples of the output scale).
    """
    first = layers[0]
    q = _quantise(np.asarray(x, dtype=np.float64), first.in_scale, first.in_zero)
    for layer in layers:
        acc = (q - layer.in_zero) @ layer.weight_q.T.astype(np.int64) + layer.bias_q
        if np.abs(acc).max(initial=0) >= 2**31:
            raise OverflowError("int8_forward: the int32 accumulator overflows")
        real = acc * (layer.in_scale * layer.weight_scale)
        lo = layer.out_zero if layer.relu else INT8_ACT[0]
        q = _quantise(real, layer.out_scale, layer.out_zero, lo)
    last = layers[-1]
    return (q - last.out_zero) * last.out_scale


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
        ``adc_range = "percentile"``; without them the worst-case range is used), and the
        activation ranges of an int8 digital platform (:func:`int8_quantised`; required in
        digital mode on an int8 platform).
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
        self.mlp = (
            MemristiveMLP(network, config, seed=seed, permute_hidden=section.permute_hidden)
            if self.mode == "memristive"
            else None
        )
        self._ledger = self.mlp.ledger if self.mlp is not None else Ledger()
        self.repair_result: RepairResult | None = None
        if self.mlp is not None and section.repair != "none":
            if repair_observations is None:
                raise ValueError("accelerator.repair needs repair_observations")
            options = RepairConfig(
                steps=section.repair_steps, rounds=section.repair_rounds, lr=section.repair_lr
            )
            self.repair_result = repair(self.mlp, repair_observations, options, seed=seed)
        if self.mlp is not None and calibration is not None and section.adc_range == "percentile":
            self.mlp.calibrate_adc(calibration)
        self._int8: list[Int8Layer] | None = None
        if self.mode == "digital" and self.platform.precision == "int8":
            if calibration is None:
                raise ValueError(
                    f"accelerator.digital_platform = {self.platform.name!r} (int8) needs "
                    "calibration observations for its activation ranges"
                )
            self._int8 = int8_quantised(network, calibration)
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
        if self._int8 is not None:
            q = int8_forward(self._int8, np.asarray(obs, dtype=float))
        else:
            torch = self._torch
            with torch.no_grad():
                x = torch.as_tensor(obs, dtype=torch.float32)[None]
                q = self.network(x)[0].numpy().astype(float)
        return StepInference(q, digital_j, digital_s, digital_j, digital_s)
