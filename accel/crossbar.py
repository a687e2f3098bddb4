"""Crossbar tiles of differential pairs: programming, reads (MVM) and their non-idealities.

Layering (after IBM aihwkit), one module each, all re-exported here: frozen configurations
(:mod:`accel.tileconfig`: :class:`CrossbarConfig` composed into :class:`TileConfig` with the
peripherals of :mod:`accel.peripherals`), tiles that simulate (:mod:`accel.tile`:
:class:`AnalogTile`, one crossbar of at most R×C pairs; :mod:`accel.tiled`:
:class:`TiledCrossbar`, a whole weight matrix split over as many tiles as it needs, read
through :mod:`accel.readpath`), and a thin network layer on top (:mod:`accel.network`).

A tile stores an R×C block of a layer's weights as conductance pairs and computes, for word-line
voltages v (one row per input), the column currents of the paper's step 4::

    I_j = Σ_i v_i·(G⁺_ij − G⁻_ij)

Physically the pair is two adjacent bit lines, so the array is R×2C devices; the two currents
of a pair are subtracted before one TIA and ADC channel (see :mod:`accel.peripherals`).

Non-idealities — each off by default, each switchable, all drawn from the generator passed in:

* **Device-to-device variation**, through programming: devices get their own Ron, Roff, v_th
  (``variation``, :class:`accel.device.Variation`), so each reaches only its own
  [1/Roff_k, 1/Ron_k]; ``programming="ideal"`` sets each device to its (clipped) target times
  (1 + ``g_sigma_d2d``·z), ``programming="write_verify"`` programs it with
  :func:`accel.programming.write_verify` (pulses, verify reads, cycle-to-cycle noise
  ``mu_v_c2c``; its energy and time go to the ledger's ``programming`` component).
* **Conductance quantisation**: ``MappingConfig.levels`` programmable levels.
* **Stuck-at faults**: each device independently stuck at 1/Ron (``stuck_on_rate``) or at 1/Roff
  (``stuck_off_rate``), whatever it was programmed to.
* **Read noise**, two models (:mod:`accel.readpath`): ``exact``, every cell's conductance
  fluctuating per read by a relative σ = ``read_sigma_c2c``, independently — the column
  current's noise is then exactly Gaussian with variance σ²·Σ_i v_i²·(G⁺_ij² + G⁻_ij²), so it
  is drawn per output (one extra matrix product) instead of per cell, the same distribution
  at a fraction of the cost; and ``output``, a Gaussian of constant σ per output
  (``out_noise``, aihwkit's model). The normals are counter-based (:mod:`accel.normals`), keyed per
  read by one draw from a ``torch.Generator`` seeded from a child of the tile's ``rng``
  (:func:`accel.readpath.noise_generator`), so programming draws do not depend on it.
* **Line resistance / IR drop** (``r_line_ohm`` per wire segment): the tile's resistive network
  is solved exactly (:func:`accel.irdrop.solve_ir_drop`) or, for small drops only, to first
  order (:func:`accel.irdrop.approx_ir_drop`). Both give a linear map from v to I, computed
  once per programming state, so a read stays one matrix product.
* **Read disturb**: when |v| exceeds a device's threshold v_th a read moves its state by
  dx = state_rate(x, v)·t_read (:func:`accel.device.state_rate`, one Euler step over the
  read: within 1e-5 relative of :func:`accel.device.read`'s integration, as tested); a
  batch's reads are summed from the state at the batch's start (each moves x by ~1e-8 for
  Table 5's device, so not updating between them errs by ~1e-16).

Every public read (:meth:`AnalogTile.read`, :meth:`TiledCrossbar.matvec`) charges the ledger
itself — dac, array, tia, adc and digital energy, critical-path time, event counters — so no
caller can forget to, from counts computed once per layer. The read itself is
:class:`accel.readpath.ReadPath`: one batched product over the stack of a layer's tiles
for the whole batch and both phases (plus one for the read-noise variance), in converter
codes, in arrays reused between calls of the same batch size (a tile or layer is
therefore not safe to call from several threads at once).

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> w = rng.uniform(-1, 1, (4, 6))
>>> layer = TiledCrossbar(w, None, TileConfig.ideal(), rng=rng)
>>> x = rng.uniform(-1, 1, (3, 6))
>>> bool(np.allclose(layer.matvec(x), x @ w.T))
True
"""

from accel.tile import AnalogTile, TileRead
from accel.tileconfig import (
    DTYPES,
    INPUT_SCALINGS,
    PROGRAMMING_METHODS,
    CrossbarConfig,
    TileConfig,
)
from accel.tiled import TiledCrossbar

__all__ = [
    "DTYPES",
    "INPUT_SCALINGS",
    "PROGRAMMING_METHODS",
    "AnalogTile",
    "CrossbarConfig",
    "TileConfig",
    "TileRead",
    "TiledCrossbar",
]
