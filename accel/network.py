"""A trained torch MLP programmed onto memristive tiles: the paper's M-DQN hardware.

:class:`MemristiveMLP` takes a torch ``nn.Sequential`` of ``Linear`` and ``ReLU`` layers (or its
``state_dict``, or a list of (weight, bias) arrays), maps every ``Linear`` onto crossbar tiles
(:class:`accel.crossbar.TiledCrossbar`) — ideally, or through write-verify programming with
device variation — and runs inference through DAC → array → TIA → ADC → digital activation,
layer by layer. Each :meth:`~MemristiveMLP.forward` returns the outputs (Q values for a
DQN) and a ledger of that call's energy and critical-path time by component; the network's
own :attr:`~MemristiveMLP.ledger` accumulates everything, programming included.

Forward is batched: one set of matrix products per tile per layer for the whole batch, never a
Python loop over samples or columns.

Examples
--------
>>> import numpy as np, torch
>>> torch.manual_seed(0)  # doctest: +ELLIPSIS
<torch._C.Generator object at ...>
>>> model = torch.nn.Sequential(
...     torch.nn.Linear(8, 16), torch.nn.ReLU(), torch.nn.Linear(16, 4))
>>> net = MemristiveMLP(model, TileConfig.ideal())
>>> x = np.random.default_rng(0).uniform(-1, 1, (5, 8))
>>> q, bill = net.forward(x)
>>> q.shape, bool(np.allclose(q, model(torch.tensor(x, dtype=torch.float32)).detach(), atol=1e-5))
((5, 4), True)
>>> bill.n_inferences, bill.energy_j["array"] > 0
(5, True)
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from accel.crossbar import TileConfig, TiledCrossbar
from accel.digital import (
    DEFAULT_PLATFORM,
    DigitalBaseline,
    DigitalPlatform,
    digital_baseline,
    io_words,
)
from accel.ledger import Ledger
from accel.mapping import map_weights
from accel.readkernel import copy_finite
from accel.readpath import noise_generator

FloatArray = NDArray[np.float64]
Layer = tuple[FloatArray, FloatArray | None]
#: The classes of :meth:`MemristiveMLP.weight_error_by_pair_class`, indexed by how many of a
#: weight's two devices are stuck.
PAIR_CLASSES = ("healthy", "one_stuck", "both_stuck")


class Inference(NamedTuple):
    """Result of :meth:`MemristiveMLP.forward`."""

    q: Any
    """Outputs, shape (B, n_out): a numpy array, or a torch tensor when the input was one."""
    ledger: Ledger
    """Energy and critical-path time of this call by component (B inferences counted)."""


def _layers_from_sequential(model: Any) -> list[Layer]:
    import torch.nn as nn

    layers: list[Layer] = []
    expect_linear = True
    for index, module in enumerate(model):
        if isinstance(module, nn.Linear):
            weight = module.weight.detach().cpu().double().numpy()
            bias = None if module.bias is None else module.bias.detach().cpu().double().numpy()
            layers.append((weight, bias))
            expect_linear = False
        elif isinstance(module, nn.ReLU) and not expect_linear:
            expect_linear = True
        else:
            raise ValueError(
                f"model[{index}] is {type(module).__name__}: only Linear layers separated by "
                "single ReLU activations are supported"
            )
    if expect_linear and layers:
        raise ValueError("the model must end with a Linear layer (the Q values are linear)")
    return layers


def _layers_from_state_dict(state: Mapping[str, Any]) -> list[Layer]:
    pattern = re.compile(r"^(.*?)(\d+)\.(weight|bias)$")
    found: dict[int, dict[str, FloatArray]] = {}
    prefixes = set()
    for key, value in state.items():
        match = pattern.match(key)
        if match is None:
            raise ValueError(f"state_dict key {key!r} is not '<index>.weight' or '<index>.bias'")
        prefixes.add(match.group(1))
        if len(prefixes) > 1:  # e.g. '0.0.weight' and '1.0.weight': nested Sequentials
            raise ValueError(
                f"state_dict keys have several prefixes ({', '.join(map(repr, sorted(prefixes)))}"
                "): give one flat nn.Sequential's state_dict"
            )
        array = value.detach().cpu().double().numpy() if hasattr(value, "detach") else value
        found.setdefault(int(match.group(2)), {})[match.group(3)] = np.asarray(array, float)
    layers = []
    for index in sorted(found):
        entry = found[index]
        if "weight" not in entry:
            raise ValueError(f"state_dict has a bias but no weight for layer {index}")
        layers.append((entry["weight"], entry.get("bias")))
    return layers


def _to_layers(model: Any) -> list[Layer]:
    """Normalise a Sequential, a state_dict or a list of (weight, bias) to arrays."""
    try:
        import torch.nn as nn

        is_sequential = isinstance(model, nn.Sequential)
    except ImportError:  # pragma: no cover - torch is a dependency
        is_sequential = False
    if is_sequential:
        layers = _layers_from_sequential(model)
    elif isinstance(model, Mapping):
        layers = _layers_from_state_dict(model)
    elif isinstance(model, Sequence):
        layers = [
            (np.asarray(w, dtype=float), None if b is None else np.asarray(b, dtype=float))
            for w, b in model
        ]
    else:
        raise ValueError(
            "model must be a torch nn.Sequential, its state_dict, or a list of (weight, bias)"
        )
    if not layers:
        raise ValueError("model has no Linear layer")
    for k, (w, b) in enumerate(layers):
        if w.ndim != 2 or 0 in w.shape:
            raise ValueError(f"layer {k}: weight must be 2-D and non-empty, got shape {w.shape}")
        if b is not None and b.shape != (w.shape[0],):
            raise ValueError(f"layer {k}: bias must have shape ({w.shape[0]},), got {b.shape}")
        if k and w.shape[1] != layers[k - 1][0].shape[0]:
            raise ValueError(
                f"layer {k}: expects {w.shape[1]} inputs but layer {k - 1} gives "
                f"{layers[k - 1][0].shape[0]}"
            )
    return layers


class MemristiveMLP:
    """A Linear/ReLU network whose layers are memristive crossbar tiles.

    Every layer but the last is followed by a digital ReLU; the last layer's outputs are
    returned as they are (Q values).

    Parameters
    ----------
    model : torch.nn.Sequential, state_dict, or list of (weight, bias)
        The trained network. A ``state_dict`` must have keys ``"<i>.weight"`` /
        ``"<i>.bias"`` (as ``nn.Sequential`` writes them); ReLU is assumed between its
        Linear layers. Weights have the torch layout (n_out, n_in).
    config : TileConfig, optional
        Tiles, peripherals and non-idealities (default :class:`TileConfig`: 8-bit DAC and
        ADC, ideal devices). ``config.crossbar.programming="write_verify"`` programs the
        devices pulse by pulse and charges the ledger's ``programming`` component.
    seed : int, optional
        Seed of the generator for all randomness (default 0); ignored when ``rng`` is given.
    rng : numpy.random.Generator, optional
        Generator for all randomness (programming, faults, read noise).
    permute_hidden : bool
        After programming, permute every hidden layer's units to move large weights off
        stuck devices (:meth:`hidden_orders`, :meth:`permute`); default False. Needs
        ``config.crossbar.fault_aware``.

    Attributes
    ----------
    layers : list of TiledCrossbar
    trained_weights : list of (weight, bias)
        The weights the network was built from (float64 arrays).
    ledger : Ledger
        Cumulative: programming, and every inference run so far.
    layer_sizes : tuple of int
        n_in, hidden sizes..., n_out.
    orders : list of ndarray of int
        Per hidden layer, the trained unit each physical hidden slot holds (identity unless
        :meth:`permute` was applied).
    """

    def __init__(
        self,
        model: Any,
        config: TileConfig | None = None,
        *,
        seed: int | None = None,
        rng: np.random.Generator | None = None,
        permute_hidden: bool = False,
    ) -> None:
        self.config = config or TileConfig()
        if permute_hidden and not self.config.crossbar.fault_aware:
            raise ValueError(
                "permute_hidden needs config.crossbar.fault_aware=True (the permutation is "
                "chosen from the march test)"
            )
        self.rng = rng if rng is not None else np.random.default_rng(0 if seed is None else seed)
        self.ledger = Ledger()
        arrays = _to_layers(model)
        self.trained_weights = arrays
        generator = noise_generator(self.rng)
        self.layers = [
            TiledCrossbar(w, b, self.config, rng=self.rng, ledger=self.ledger, generator=generator)
            for w, b in arrays
        ]
        self.layer_sizes = (arrays[0][0].shape[1], *(w.shape[0] for w, _ in arrays))
        self._activation_energy_j, self._activation_time_s = self._activation_costs()
        self.orders = [np.arange(n) for n in self.layer_sizes[1:-1]]
        if permute_hidden:
            self.permute(self.hidden_orders())

    @property
    def n_in(self) -> int:
        return self.layer_sizes[0]

    @property
    def n_out(self) -> int:
        return self.layer_sizes[-1]

    @property
    def n_tiles(self) -> int:
        """Tiles used by all layers."""
        return sum(layer.n_tiles for layer in self.layers)

    def forward(self, x: ArrayLike | torch.Tensor) -> Inference:
        """Run a batch through the tiles.

        Parameters
        ----------
        x : array_like or torch.Tensor, shape (B, n_in) or (n_in,)
            Inputs (for a DQN: fused state features).

        Returns
        -------
        Inference
            ``q`` of shape (B, n_out) (or (n_out,) for a 1-D input), a torch tensor if
            ``x`` was one; ``ledger`` of this call. The call is also added to
            :attr:`ledger`.
        """
        if isinstance(x, torch.Tensor):
            array = x.detach().cpu().double().numpy()
        else:
            array = np.asarray(x, dtype=float)
        single = array.ndim == 1
        if single:
            array = array[None, :]
        if array.ndim != 2 or array.shape[1] != self.n_in:
            raise ValueError(
                f"x must have shape (B, {self.n_in}) or ({self.n_in},), got {np.shape(x)}"
            )
        batch = array.shape[0]
        h = self.layers[0].input_buffer(batch)
        if not copy_finite(array, h):
            raise ValueError("x must be finite (no NaN or inf)")
        bill = Ledger()
        for k, layer in enumerate(self.layers):
            if k + 1 < len(self.layers):
                following = self.layers[k + 1].input_buffer(batch)
                # y into the next layer's inputs (its first n_out columns; the last is its
                # bias input), with the digital ReLU on the read's output
                layer.run(h, bill, following, relu=True)
                h = following
            else:
                out = np.empty((batch, layer.n_out), dtype=h.dtype)
                layer.run(h, bill, out)
        bill.charge("digital", batch * self._activation_energy_j, batch * self._activation_time_s)
        bill.count_inferences(batch)
        self.ledger.merge(bill)
        q = out[0] if single else out
        if isinstance(x, torch.Tensor):
            q = torch.as_tensor(q, dtype=x.dtype)
        return Inference(q, bill)

    __call__ = forward

    def calibrate_adc(self, x: ArrayLike, percentile: float | None = None) -> MemristiveMLP:
        """Calibrate every layer's ADC ranges from a representative input set.

        The inputs run layer by layer: each layer's columns get the ``percentile``-th
        percentile of their noise-free TIA outputs as ADC full scale
        (:meth:`accel.crossbar.TiledCrossbar.calibrate_adc`), and its noise-free outputs
        through the calibrated converters, after the ReLU, calibrate the next layer.
        Needs ``config.adc.adc_range="percentile"`` (the default); a network never
        calibrated uses the worst-case range. Nothing is charged to :attr:`ledger`, and no
        read noise is drawn.

        Parameters
        ----------
        x : array_like or torch.Tensor, shape (B, n_in)
            Calibration inputs (for a DQN: observations of the states it will meet).
        percentile : float, optional
            In (0, 100]; default ``config.adc.adc_range_percentile``.

        Returns
        -------
        MemristiveMLP
            ``self``.
        """
        array = np.asarray(x.detach().cpu().double().numpy() if hasattr(x, "detach") else x)
        array = np.asarray(array, dtype=float)
        if array.ndim != 2 or array.shape[1] != self.n_in or array.shape[0] == 0:
            raise ValueError(f"x must have shape (B, {self.n_in}) with B >= 1, got {array.shape}")
        h = array
        for k, layer in enumerate(self.layers):
            h = layer.calibrate_adc(h, percentile)
            if k + 1 < len(self.layers):
                np.maximum(h, 0.0, out=h)  # the digital ReLU
        return self

    @property
    def adc_calibrated(self) -> bool:
        """Whether every layer's ADC ranges have been calibrated (:meth:`calibrate_adc`)."""
        return all(layer.adc_calibrated for layer in self.layers)

    def _activation_costs(self) -> tuple[float, float]:
        """Per sample, the digital energy [J] and time [s] of the activation buffer.

        Every value of :func:`accel.digital.io_words` (inputs read, hidden values written
        and read, outputs written) is one 32-bit access of the buffer — the digital unit
        works in fp32 — charged as the digital platforms' buffer traffic is; each hidden
        value also takes a ReLU (one compare). Time: the accesses over the buffer bus.
        """
        d = self.config.digital
        words = io_words(self.layer_sizes)
        hidden = sum(self.layer_sizes[1:-1])
        return hidden * d.add_fp32_j + words * d.sram_word_j, d.buffer_time_s(words)

    def predict(self, x: ArrayLike) -> NDArray[np.int64]:
        """Greedy actions argmax_a Q(x, a), shape (B,) (charges the ledger like forward)."""
        q = self.forward(x).q
        q = q.detach().numpy() if hasattr(q, "detach") else q
        return np.argmax(q, axis=-1)

    def effective_weights(self) -> list[tuple[FloatArray, FloatArray | None]]:
        """Per layer, the (weight (n_out, n_in), bias (n_out,)) the stored conductances implement.

        k·(G⁺ − G⁻) of the devices as programmed — with variation, faults, quantisation and
        (with line resistance) the network's transfer matrix — but without the DAC/ADC
        quantisation and read noise, which differ per read. In the trained network's unit
        order (a :meth:`permute` undone), so compare with the trained weights directly to
        study policy drift.
        """
        out = []
        for k, layer in enumerate(self.layers):
            w, b = layer.effective_weights()
            rows, cols = self._inverse(k + 1), self._inverse(k)
            out.append((w[rows][:, cols], None if b is None else b[rows]))
        return out

    def weight_error_by_pair_class(self) -> dict[str, float]:
        """Where the programmed weights' error lies, by how many of each pair's devices are
        stuck (:data:`PAIR_CLASSES`; the march test's defect map,
        :meth:`~accel.crossbar.TiledCrossbar.stuck_conductances`).

        Per class c, over every layer's augmented matrix [Wᵀ; b] in the chip's unit order
        (A_eff = :meth:`~accel.crossbar.TiledCrossbar.effective_augmented`, A =
        :attr:`chip_weights`, the trained weights):

            e_c = Σ_{weights of class c} (A_eff − A)² / Σ_all A²   [-]

        so Σ_c e_c is the squared relative error ‖A_eff − A‖²/‖A‖² of all weights and biases
        together. A pair with both devices stuck holds one value whatever it is asked, so its
        share is what fault-aware programming, spares and permutation leave; a repair or a
        compensation that targets it has to act through the other weights.
        """
        shares = dict.fromkeys(PAIR_CLASSES, 0.0)
        norm = 0.0
        for layer, trained in zip(self.layers, self.chip_weights, strict=True):
            g_pos, g_neg = layer.stuck_conductances()
            stuck = np.isfinite(g_pos).astype(int) + np.isfinite(g_neg).astype(int)
            squared = (layer.effective_augmented() - trained) ** 2
            norm += float(np.sum(trained**2))
            for n, name in enumerate(PAIR_CLASSES):
                shares[name] += float(squared[stuck == n].sum())
        return {name: value / norm if norm > 0 else math.inf for name, value in shares.items()}

    def _order(
        self, boundary: int, orders: list[NDArray[np.int64]] | None = None
    ) -> NDArray[np.int64]:
        """The unit order at layer boundary ``boundary`` (0: inputs, L: outputs; identity
        there) of ``orders`` (default :attr:`orders`)."""
        if 0 < boundary < len(self.layers):
            return (self.orders if orders is None else orders)[boundary - 1]
        return np.arange(self.layer_sizes[boundary])

    def _inverse(self, boundary: int) -> NDArray[np.int64]:
        return np.argsort(self._order(boundary))

    @property
    def chip_weights(self) -> list[FloatArray]:
        """Per layer, the trained augmented matrix [Wᵀ; b] (n_rows, n_out) in the chip's unit
        order (:attr:`orders`): what the layer was asked to hold."""
        out = []
        for k, (w, b) in enumerate(self.trained_weights):
            aug = w.T[self._order(k)][:, self._order(k + 1)]
            out.append(aug if b is None else np.vstack([aug, b[None, self._order(k + 1)]]))
        return out

    def hidden_orders(self) -> list[NDArray[np.int64]]:
        """Per hidden layer, the unit order that puts the least weight error on the chip's
        defects (one sweep of Hungarian assignments over the hidden layers).

        Permuting the units of hidden layer l — the columns of layer l's matrix and the
        rows of layer l+1's together — leaves the network's function unchanged in exact
        arithmetic (ReLU acts per unit), but moves each unit's weights onto other devices.
        With the defects known (march test: :meth:`TiledCrossbar.weight_bounds`, what each
        pair can still hold), placing unit u in slot p costs the fault-aware residual

            C_up = Σ_i (a_iu − clip(a_iu, lo_ip, hi_ip))² + Σ_j (b_uj − clip(b_uj, lo'_pj, hi'_pj))²

        of its incoming weights a (layer l, bias row included, rows in the chip's order) and
        outgoing weights b (layer l+1, columns in the chip's order), at the layer's own k
        (permutation changes no max |w|). Each layer's order is the minimum-cost assignment
        (Hungarian method, :func:`scipy.optimize.linear_sum_assignment`) given the others,
        layers taken in turn from the input side; an order is kept only if it costs less
        than the present one. Moving significant weights off defective cells by remapping
        follows Liu, Hu, Strachan and Li, "Rescuing memristor-based neuromorphic design
        with high defects", DAC 2017, and Xia et al., "Fault-tolerant training with on-line
        fault detection for RRAM-based neural computing systems", DAC 2017 (a re-mapping
        scheme; both cited from their abstracts); the unit-permutation cost is ours.
        """
        from scipy.optimize import linear_sum_assignment

        targets = self._mapped_weights()
        bounds = [layer.weight_bounds() for layer in self.layers]
        orders = [order.copy() for order in self.orders]
        for h in range(len(orders)):
            layer, after = h, h + 1
            n_in, n_rows = self.layer_sizes[layer], self.layers[layer].n_rows
            rows_in = np.r_[self._order(layer, orders), np.arange(n_in, n_rows)]
            a = targets[layer][rows_in]  # (n_rows, units), columns in trained order
            lo, hi = bounds[layer]
            cost = np.square(a[:, :, None] - np.clip(a[:, :, None], lo[:, None], hi[:, None]))
            cost = cost.sum(axis=0)
            units = a.shape[1]
            b = targets[after][:units][:, self._order(after + 1, orders)]
            lo2, hi2 = (x[:units] for x in bounds[after])
            cost2 = np.square(b[:, None] - np.clip(b[:, None], lo2[None], hi2[None]))
            cost = cost + cost2.sum(axis=2)
            _, slot = linear_sum_assignment(cost)
            best = np.argsort(slot)  # best[p] = the unit placed in slot p
            now = orders[h]
            if cost[best, np.arange(units)].sum() < cost[now, np.arange(units)].sum():
                orders[h] = best
        return orders

    def _mapped_weights(self) -> list[FloatArray]:
        """Per layer, k·(G⁺ − G⁻) of the trained augmented matrix's targets (its mapping's
        quantisation included), in the trained unit order."""
        out = []
        for w, b in self.trained_weights:
            aug = w.T if b is None else np.vstack([w.T, b[None, :]])
            mapped = map_weights(aug, self.config.mapping)
            out.append(mapped.k_s_inv * (mapped.g_pos - mapped.g_neg))
        return out

    def permute(self, orders: Sequence[ArrayLike]) -> int:
        """Re-program the hidden units into ``orders`` (per hidden layer, the trained unit
        each physical slot holds); return the devices written.

        Every layer is re-programmed toward its trained (mapped) matrix with rows and
        columns in the new order (:meth:`TiledCrossbar.reprogram`: only healthy devices
        whose target changed are written, from their present states, charged to
        :attr:`ledger` as ``programming``; counter ``permutation_devices_written``), and
        the uncalibrated ADC ranges are recomputed for the new columns. The forward pass
        and :meth:`effective_weights` are in the trained order as before. The chip learns
        its defects at the first programming, so the re-programming is charged on top of
        it; a flow that runs the march test before programming would program once.
        """
        new = [np.asarray(o, dtype=np.int64) for o in orders]
        sizes = self.layer_sizes[1:-1]
        if len(new) != len(sizes) or any(
            o.shape != (n,) or not np.array_equal(np.sort(o), np.arange(n))
            for o, n in zip(new, sizes, strict=False)
        ):
            raise ValueError(f"orders must be one permutation per hidden layer of sizes {sizes}")
        self.orders = new
        targets = self._mapped_weights()
        written = 0
        for k, (layer, aug) in enumerate(zip(self.layers, targets, strict=True)):
            rows = np.r_[self._order(k), np.arange(self.layer_sizes[k], layer.n_rows)]
            written += layer.reprogram(aug[rows][:, self._order(k + 1)])
            layer.reset_adc_ranges()
        self.ledger.count("permutation_devices_written", written)
        return written

    def to_torch(self) -> Any:
        """A float32 ``nn.Sequential`` with the :meth:`effective_weights`."""
        return _sequential(self.effective_weights())

    def digital_baseline(
        self, platform: str | DigitalPlatform = DEFAULT_PLATFORM, *, batch: int = 1
    ) -> DigitalBaseline:
        """The same network on a digital platform (:mod:`accel.digital`): modelled energy and
        latency, the activation buffer charged as on the accelerator."""
        return digital_baseline(self.layer_sizes, platform, batch=batch, buffer=self.config.digital)

    def trained_model(self) -> Any:
        """The trained weights as a float32 torch ``nn.Sequential``."""
        return _sequential(self.trained_weights)

    def __repr__(self) -> str:
        sizes = "→".join(str(n) for n in self.layer_sizes)
        return f"MemristiveMLP({sizes}, tiles={self.n_tiles})"


def _sequential(layers: Sequence[Layer]) -> Any:
    """A float32 torch ``nn.Sequential`` of Linear layers with ReLU between them."""
    import torch
    import torch.nn as nn

    modules: list[nn.Module] = []
    for k, (w, b) in enumerate(layers):
        linear = nn.Linear(w.shape[1], w.shape[0], bias=b is not None)
        with torch.no_grad():
            linear.weight.copy_(torch.as_tensor(w, dtype=torch.float32))
            if b is not None:
                linear.bias.copy_(torch.as_tensor(b, dtype=torch.float32))
        modules.append(linear)
        if k < len(layers) - 1:
            modules.append(nn.ReLU())
    return nn.Sequential(*modules)


def relative_error(y: ArrayLike, y_ideal: ArrayLike) -> float:
    """‖y − y_ideal‖/‖y_ideal‖ (Frobenius norms); ``inf`` when y_ideal is all zero."""
    y, y_ideal = np.asarray(y, dtype=float), np.asarray(y_ideal, dtype=float)
    norm = float(np.linalg.norm(y_ideal))
    return float(np.linalg.norm(y - y_ideal)) / norm if norm > 0 else math.inf
