"""One crossbar tile of differential pairs: programming, faults, calibration and reads.

Re-exported by :mod:`accel.crossbar`, whose docstring describes the non-idealities.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from accel.device import DeviceArray, Variation, state_rate
from accel.irdrop import IR_DROP_SOLVERS
from accel.ledger import COMPONENTS, Ledger
from accel.programming import WriteVerifyConfig, write_verify
from accel.readpath import (
    Conversion,
    ReadPath,
    TileBlock,
    code_current_a,
    count_clipped,
    noise_generator,
)
from accel.tileconfig import TileConfig

FloatArray = NDArray[np.float64]


class TileRead(NamedTuple):
    """Result of :meth:`AnalogTile.read`."""

    current_a: FloatArray
    """Column currents after TIA and ADC, referred back to the array [A], shape (B, C)."""
    reads: int
    """Input phases read (B, plus the second phases of two-phase inputs); each takes
    ``dac.reads_per_input`` array reads (one, or one per bit when bit-serial)."""
    time_s: dict[str, float]
    """Critical-path time of these reads by component [s] (tiles of a layer run in parallel,
    so the caller charges it: see :meth:`TiledCrossbar.matvec`)."""


def _interleave(pos: FloatArray, neg: FloatArray) -> FloatArray:
    """(R, C) pairs → (R, 2C) physical columns [+0, −0, +1, −1, ...]."""
    out = np.empty((pos.shape[0], 2 * pos.shape[1]))
    out[:, 0::2] = pos
    out[:, 1::2] = neg
    return out


class AnalogTile:
    """One crossbar of at most R×C differential pairs with its DACs, TIAs and ADCs.

    Parameters
    ----------
    g_pos_target, g_neg_target : array_like, shape (r, c)
        Conductance targets [S], r <= ``rows``, c <= ``cols`` of the crossbar config.
    config : TileConfig
    rng : numpy.random.Generator
        Source of variation and faults (and, through a spawned child, of read noise).
    ledger : Ledger, optional
        Charged with the programming energy and time.
    generator : torch.Generator, optional
        Source of read noise; default :func:`accel.readpath.noise_generator` of ``rng``.

    Attributes
    ----------
    rows, cols : int
        Word lines and differential pairs in use.
    devices : accel.device.DeviceArray
        The r·2c devices, row-major over the physical columns (interleaved +, −).
    x : ndarray, shape (r·2c,)
        Their states [-].
    g_pos, g_neg : ndarray, shape (r, c)
        The conductances the devices really hold [S] (after programming and faults).
    r_f_ohm : float
        TIA feedback resistance [Ω].
    adc_v_fs : ndarray, shape (c,)
        ADC full scale per column [V].
    adc_calibrated : bool
        Whether :meth:`calibrate_adc` has set ``adc_v_fs`` from calibration inputs (with
        ``adc_range="percentile"``; until then the worst case).
    tia_on_s : float
        Time the tile's TIAs are on per array read [s]: t_read + settling + the serialised
        conversions of the shared ADCs, during which each holds its output.
    unit_a : ndarray, shape (c,)
        Current of one ADC code per column [A] (:class:`accel.readpath.ReadPath`).
    read_energy_j, read_time_s : ndarray, shape (len(COMPONENTS),)
        Energy [J] and critical-path time [s] of one input phase's read by ledger component
        (all ``dac.reads_per_input`` array reads of it), without the array energy (which
        depends on the inputs).
    stuck : ndarray of bool, shape (r, 2c)
        Devices with a stuck-at fault (the truth; :meth:`defect_map` is what a verify read
        finds).
    g_target : ndarray, shape (r, 2c)
        The conductance each device was programmed toward [S] (after fault-aware
        compensation), interleaved pairs.
    spare_of : ndarray of int, shape (c,)
        The spare pair each column was moved to, −1 for its own (``spare_cols``; with
        spares, :attr:`devices`, :attr:`stuck` and the maps are those of the devices in use).
    spare_stuck : ndarray of bool, shape (r, 2·spare_cols)
        Stuck-at faults of the spare devices (used or not).
    """

    def __init__(
        self,
        g_pos_target: ArrayLike,
        g_neg_target: ArrayLike,
        config: TileConfig,
        rng: np.random.Generator,
        ledger: Ledger | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        target_pos = np.asarray(g_pos_target, dtype=float)
        target_neg = np.asarray(g_neg_target, dtype=float)
        self.config, self.rng, self.ledger = config, rng, ledger
        xbar = config.crossbar
        if target_pos.shape != target_neg.shape or target_pos.ndim != 2:
            raise ValueError("g_pos_target and g_neg_target must be 2-D arrays of one shape")
        rows, cols = target_pos.shape
        if rows > xbar.rows or cols > xbar.cols:
            raise ValueError(
                f"a tile holds at most {xbar.rows}×{xbar.cols} pairs, got {rows}×{cols}"
            )
        self.rows, self.cols = rows, cols
        self._generator = generator if generator is not None else noise_generator(rng)
        self._disturbed = 0
        n = rows * 2 * cols
        self.devices = (
            DeviceArray.sample(xbar.device, n, xbar.variation, rng)
            if xbar.variation != Variation()
            else DeviceArray.nominal(xbar.device, n)
        )
        self._program(_interleave(target_pos, target_neg))
        dac, tia, mapping = config.dac, config.tia, config.mapping
        self.r_f_ohm = tia.tia_r_f_ohm or tia.tia_v_swing / (
            xbar.rows * dac.dac_v_max * (mapping.g_max_s - mapping.g_min_s)
        )
        self._dac_step_v = dac.dac_v_max / (dac.codes or 1)  # volts per DAC code
        self._update_conductances()
        self._compensate_ir_drop(target_pos - target_neg)
        self.adc_v_fs = self._initial_adc_range()
        self.adc_calibrated = False
        self._read_path: ReadPath | None = None
        self.read_energy_j, self.read_time_s = self._read_costs()

    @property
    def unit_a(self) -> FloatArray:
        """Current of one ADC code per column [A], shape (c,)
        (:func:`accel.readpath.code_current_a`)."""
        return code_current_a(self._conversion())

    @property
    def read_path(self) -> ReadPath:
        """The precomputed read of the current programming state, this tile alone (built on
        first use: a layer reads its tiles through its own :class:`ReadPath`)."""
        if self._read_path is None:
            cfg = self.config
            self._read_path = ReadPath(
                [[self.block()]], cfg.dac, cfg.crossbar.t_read_s, cfg.dtype, self._generator
            )
        return self._read_path

    # -- programming ---------------------------------------------------------------------------

    def _program(self, target: FloatArray) -> None:
        """Set the devices' states from the targets (R, 2C interleaved pairs), with the
        stuck-at faults; with ``fault_aware`` the faults are drawn first and the targets of
        their partners compensated (:meth:`_compensate`)."""
        xbar = self.config.crossbar
        self.spare_of = np.full(self.cols, -1)
        self.spare_stuck = np.zeros((self.rows, 2 * xbar.spare_cols), dtype=bool)
        if xbar.fault_aware:
            stuck_on, stuck_off = self._draw_faults(target.size)
            if xbar.spare_cols:
                stuck_on, stuck_off = self._use_spares(target, stuck_on, stuck_off)
        dev = self.devices
        lo, hi = 1.0 / dev.r_off_ohm, 1.0 / dev.r_on_ohm
        if xbar.fault_aware:
            flat = self._compensate(target, stuck_on, stuck_off, lo, hi).ravel()
        else:
            flat = target.ravel()
        x = self._write(flat, dev, None, np.arange(flat.size) // (2 * self.cols))
        if not xbar.fault_aware:
            stuck_on, stuck_off = self._draw_faults(flat.size)
        x = np.where(stuck_on, 1.0, np.where(stuck_off, 0.0, x))
        self.stuck = (stuck_on | stuck_off).reshape(self.rows, 2 * self.cols)
        self.g_target = np.clip(flat, lo, hi).reshape(self.stuck.shape)
        self.x = x
        if self.ledger is not None:
            found = self.defect_map()
            self.ledger.count("stuck_on_detected", int(np.count_nonzero(found == 1)))
            self.ledger.count("stuck_off_detected", int(np.count_nonzero(found == -1)))

    def _use_spares(
        self, target: FloatArray, stuck_on: NDArray[np.bool_], stuck_off: NDArray[np.bool_]
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Move the worst columns onto spare pairs; return the fault masks of the devices in
        use (logical layout, (r·2c,)).

        The spares' devices (variation, then stuck-at faults at the array's rates) are drawn
        from a generator spawned from the chip's (:meth:`numpy.random.Generator.spawn` takes
        no draws from its parent), so every tile's main array is the same with and without
        spares. With the faults known (march test), each column j's fault-aware residual
        e_j = Σ_i (ΔG_ij,stored − ΔG_ij)² (:func:`_residual`: the healthy partner restores
        ΔG within its range) ranks the columns; the ``spare_cols`` worst with e_j > 0 are
        assigned to the spares by a minimum-cost matching (Hungarian method,
        :func:`scipy.optimize.linear_sum_assignment`) of the residual each spare pair would
        leave them, and a column moves only where its spare does better than its own pair.
        A moved column's devices are replaced by its spare's in :attr:`devices` (the
        retired pair is not programmed; the switch matrix routes the spare to the column's
        TIA and ADC, so a read converts as many columns as before). The physical spare
        devices and switches are counted in the ledger (``spare_devices``,
        ``spare_switches``, ``spare_columns_used``).
        """
        from scipy.optimize import linear_sum_assignment

        xbar = self.config.crossbar
        r, c, s = self.rows, self.cols, xbar.spare_cols
        n_spare = r * 2 * s
        (rng,) = self.rng.spawn(1)
        spares = (
            DeviceArray.sample(xbar.device, n_spare, xbar.variation, rng)
            if xbar.variation != Variation()
            else DeviceArray.nominal(xbar.device, n_spare)
        )
        spare_on, spare_off = self._draw_faults(n_spare, rng)
        self.spare_stuck = (spare_on | spare_off).reshape(r, 2 * s)
        main = self.devices
        bounds = [(1.0 / d.r_off_ohm).reshape(r, -1) for d in (main, spares)]
        tops = [(1.0 / d.r_on_ohm).reshape(r, -1) for d in (main, spares)]
        own = _residual(target, stuck_on, stuck_off, bounds[0], tops[0])
        error = np.square(own).sum(axis=0)
        worst = [j for j in np.argsort(-error, kind="stable")[:s] if error[j] > 0]
        if worst:
            m = len(worst)
            # Candidate j on spare k: (r, m, s, 2) targets beside (r, 1, s, 2) spare devices.
            cand = target.reshape(r, c, 2)[:, worst, None, :]
            tile4 = np.broadcast_to(cand, (r, m, s, 2)).reshape(r, 2 * m * s)

            def spread(a: NDArray) -> NDArray:
                return np.broadcast_to(a.reshape(r, 1, s, 2), (r, m, s, 2)).reshape(r, -1)

            on4, off4 = spread(spare_on), spread(spare_off)
            res = _residual(tile4, on4, off4, spread(bounds[1]), spread(tops[1]))
            cost = np.square(res).sum(axis=0).reshape(m, s)
            rows_, cols_ = linear_sum_assignment(cost)
            for a, k in zip(rows_, cols_, strict=True):
                if cost[a, k] < error[worst[a]]:
                    self.spare_of[worst[a]] = k
        index = np.arange(r * 2 * c).reshape(r, 2 * c)
        spare_index = main.n + np.arange(n_spare).reshape(r, 2 * s)
        for j in np.flatnonzero(self.spare_of >= 0):
            k = self.spare_of[j]
            index[:, 2 * j : 2 * j + 2] = spare_index[:, 2 * k : 2 * k + 2]
        joined = DeviceArray(
            main.params,
            *(
                np.concatenate([getattr(main, name), getattr(spares, name)])
                for name in ("r_on_ohm", "r_off_ohm", "x0", "v_th_v", "mu_v_m2_per_vs")
            ),
        )
        flat = index.ravel()
        self.devices = joined.take(flat)
        if self.ledger is not None:
            self.ledger.count("spare_devices", xbar.rows * 2 * s)
            self.ledger.count("spare_switches", 2 * s * xbar.cols)
            self.ledger.count("spare_columns_used", int(np.count_nonzero(self.spare_of >= 0)))
        return (
            np.concatenate([stuck_on, spare_on])[flat],
            np.concatenate([stuck_off, spare_off])[flat],
        )

    def _write(
        self,
        g_s: FloatArray,
        devices: DeviceArray,
        x_start: FloatArray | None,
        rows: NDArray[np.int64],
    ) -> FloatArray:
        """Program ``devices`` toward the conductances ``g_s`` [S] (clipped to each device's
        range; ideal programming's error applies before the clip) by the configured method,
        from ``x_start`` (``None``: the devices' initial states); return their new states.
        ``rows`` is each device's word line: write-verify's energy, time (devices of one word
        line together, word lines one after another), pulses and unconverged devices are
        charged to the ledger."""
        xbar = self.config.crossbar
        if xbar.programming == "ideal":
            g = g_s
            if xbar.g_sigma_d2d > 0:
                g = g * (1.0 + xbar.g_sigma_d2d * self.rng.standard_normal(g_s.size))
            lo, hi = 1.0 / devices.r_off_ohm, 1.0 / devices.r_on_ohm
            return devices.x_for_conductance(np.clip(g, lo, hi))
        result = write_verify(
            devices,
            np.clip(g_s, 1.0 / devices.r_off_ohm, 1.0 / devices.r_on_ohm),
            xbar.write_verify_config,
            self.rng,
            x_start=x_start,
            mu_v_c2c=xbar.variation.mu_v_c2c,
        )
        if self.ledger is not None:
            per_row = np.zeros(self.rows)
            np.maximum.at(per_row, rows, result.time_s)
            self.ledger.charge("programming", float(result.energy_j.sum()), float(per_row.sum()))
            self.ledger.count("programming_pulses", int(result.pulses.sum()))
            self.ledger.count("programming_unconverged", int((~result.converged).sum()))
        return result.x

    def pair_dg_bounds(self) -> tuple[FloatArray, FloatArray]:
        """The range [lo, hi] of ΔG = G⁺ − G⁻ each pair can still be programmed to [S], (r, c).

        What the chip knows from its march test (:meth:`march_map`), which writes every
        device to both of its states and reads it: a stuck device holds the conductance it
        reads; any other device can take any conductance in its own [1/Roff_k, 1/Ron_k].
        So lo = min G⁺ − max G⁻ and hi = max G⁺ − min G⁻ over the pair's devices: about
        ±(G_max − G_min) for a healthy pair, [G_s − max G⁻, G_s − min G⁻] for a stuck G⁺ at
        G_s, and so on; one point for two stuck devices (Xia et al., "Fault-tolerant
        training with on-line fault detection for RRAM-based neural computing systems", DAC
        2017, constrain retraining the same way).
        """
        found = self.march_map() != 0
        dev = self.devices
        g = dev.conductance(self.x).reshape(found.shape)
        own_lo = np.broadcast_to(1.0 / dev.r_off_ohm, g.size).reshape(g.shape)
        own_hi = np.broadcast_to(1.0 / dev.r_on_ohm, g.size).reshape(g.shape)
        dev_lo = np.where(found, g, own_lo)
        dev_hi = np.where(found, g, own_hi)
        return dev_lo[:, 0::2] - dev_hi[:, 1::2], dev_hi[:, 0::2] - dev_lo[:, 1::2]

    def reprogram(self, dg_target_s: ArrayLike) -> int:
        """Re-program the pairs toward new differences ΔG (r, c) [S]; return devices written.

        Each ΔG is mapped like :func:`accel.mapping.map_weights` (the device of its sign at
        G_min + |ΔG|, the other at G_min; a device saturates at its own 1/Ron, which may lie
        above the mapping's G_max), then the partner of every device in the
        :meth:`march_map` is compensated (:meth:`_compensate`) whatever ``fault_aware``
        says: the repair knows its defects. Only healthy devices whose target changed are
        programmed, from their present states (write-verify charges the ledger; a device
        already within tolerance takes its verify read and no pulse). With
        ``ir_compensation_passes`` the IR drop is then compensated toward the same ΔG
        (:meth:`_compensate_ir_drop`; its writes are counted in the return value too). The
        read path is rebuilt (the ADC ranges are kept).
        """
        dg = np.asarray(dg_target_s, dtype=float)
        if dg.shape != (self.rows, self.cols) or not np.all(np.isfinite(dg)):
            raise ValueError(f"dg_target_s must be finite with shape {(self.rows, self.cols)}")
        return self._write_pairs(dg) + self._compensate_ir_drop(dg)

    def _write_pairs(self, dg: FloatArray) -> int:
        """:meth:`reprogram`'s write of the pairs toward ΔG ``dg`` (r, c) [S], without IR-drop
        compensation; return the devices written."""
        g_min, dev = self.config.mapping.g_min_s, self.devices
        pos = g_min + np.maximum(dg, 0.0)
        neg = g_min + np.maximum(-dg, 0.0)
        found = self.march_map().ravel()
        lo, hi = 1.0 / dev.r_off_ohm, 1.0 / dev.r_on_ohm
        target = self._compensate(_interleave(pos, neg), found == 1, found == -1, lo, hi)
        flat = np.clip(target.ravel(), lo, hi)
        moved = ~np.isclose(flat, self.g_target.ravel(), rtol=1e-9, atol=0)  # not rounding
        changed = np.flatnonzero((found == 0) & moved)
        if changed.size:
            rows = changed // (2 * self.cols)
            x = self.x.copy()
            x[changed] = self._write(flat[changed], dev.take(changed), self.x[changed], rows)
            self.x = x
            g_target = self.g_target.ravel().copy()
            g_target[changed] = flat[changed]
            self.g_target = g_target.reshape(self.stuck.shape)
            self._refresh()
        return int(changed.size)

    def _compensate_ir_drop(self, dg_wanted: FloatArray) -> int:
        """Pre-distort the pairs so that the read, IR drop included, applies ``dg_wanted``
        (r, c) [S]; return the devices written (``ir_compensation_passes`` passes, none
        without line resistance).

        The effective ΔG_eff(G) (:meth:`effective_dg`, the network solved from the
        conductances the devices hold) is attenuated, mostly cell by cell (the wire between
        a cell and its driver and TIA), so the fixed-point iteration

            c_{n+1} = clip(c_n + (ΔG_wanted − ΔG_eff(c_n)), lo, hi),  c_0 = ΔG_wanted,

        with [lo, hi] the range each pair can still hold (:meth:`pair_dg_bounds`: the
        devices' own [1/Roff, 1/Ron], stuck devices at their values), contracts by about the
        relative drop per pass where that drop is well below 1. The programmer knows what
        it needs: the devices' conductances from its verify reads of each device alone
        (exact in this model) and the wire resistance from the design; reading every
        device, it finds the stuck ones too, so each pass compensates their partners
        (:meth:`_write_pairs`) even on a chip programmed without ``fault_aware``. A pair
        that would need more than its range saturates (the drop it cannot undo stays: a
        mapping whose G_max lies below 1/Ron leaves headroom), and each pass's write-verify
        leaves its tolerance (a correction within it writes nothing). Once pairs saturate
        the error need not fall every pass (the saturated pairs' neighbours still draw more
        current). Every pass is charged to the ledger as ``programming``, its writes
        counted as ``ir_compensation_writes``.
        """
        xbar = self.config.crossbar
        if xbar.r_line_ohm == 0 or xbar.ir_compensation_passes == 0:
            return 0
        lo, hi = self.pair_dg_bounds()
        command, written = dg_wanted, 0
        for _ in range(xbar.ir_compensation_passes):
            command = np.clip(command + (dg_wanted - self._dg), lo, hi)
            written += self._write_pairs(command)
        if self.ledger is not None:
            self.ledger.count("ir_compensation_writes", written)
        return written

    def defect_map(self, rel_tol: float | None = None) -> NDArray[np.int8]:
        """What a final verify read of every device finds, shape (r, 2c): +1 stuck on, −1
        stuck off, 0 otherwise.

        A device is flagged when it reads at one of its own bounds (1/Ron: on, 1/Roff: off,
        to 1e-9 relative) although its target lies further than ``rel_tol`` (default the
        write-verify tolerance, 2 %) from that bound — the verify failed and the device sits
        where a stuck cell sits. A stuck device whose target happens to be its stuck value
        is not found, and need not be: it holds its target.
        """
        dev = self.devices
        tol = (
            rel_tol
            if rel_tol is not None
            else (self.config.crossbar.write_verify_config or WriteVerifyConfig()).rel_tol
        )
        shape = self.stuck.shape
        g = dev.conductance(self.x).reshape(shape)
        lo = np.broadcast_to(1.0 / dev.r_off_ohm, g.size).reshape(shape)
        hi = np.broadcast_to(1.0 / dev.r_on_ohm, g.size).reshape(shape)
        target = self.g_target
        at_hi = np.isclose(g, hi, rtol=1e-9, atol=0) & (np.abs(target - hi) > tol * target)
        at_lo = np.isclose(g, lo, rtol=1e-9, atol=0) & (np.abs(target - lo) > tol * target)
        return np.where(at_hi, 1, np.where(at_lo, -1, 0)).astype(np.int8)

    def march_map(self) -> NDArray[np.int8]:
        """What a march test finds, shape (r, 2c): +1 stuck on, −1 stuck off, 0 otherwise.

        A march test writes every cell to both states and reads it after each write, so it
        finds every stuck-at fault, including those :meth:`defect_map` misses because the
        device's target is its stuck value (March C−, van de Goor, "Testing semiconductor
        memories", 1991; applied to a 4 Mb RRAM chip by Chen et al., IEEE Trans. Computers
        64(1), 2015). It is what ``fault_aware`` programming and :meth:`reprogram` assume is
        known; a post-fabrication test, not charged to the ledger.
        """
        x = self.x.reshape(self.stuck.shape)
        return np.where(self.stuck, np.where(x >= 0.5, 1, -1), 0).astype(np.int8)

    def _draw_faults(
        self, n: int, rng: np.random.Generator | None = None
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Stuck-on and stuck-off masks of ``n`` devices (one uniform draw each, from ``rng``,
        by default the chip's)."""
        xbar = self.config.crossbar
        draw = (self.rng if rng is None else rng).random(n)
        stuck_on = draw < xbar.stuck_on_rate
        stuck_off = (draw >= xbar.stuck_on_rate) & (draw < xbar.stuck_on_rate + xbar.stuck_off_rate)
        return stuck_on, stuck_off

    @staticmethod
    def _compensate(
        target: FloatArray,
        stuck_on: NDArray[np.bool_],
        stuck_off: NDArray[np.bool_],
        lo: FloatArray,
        hi: FloatArray,
    ) -> FloatArray:
        """Targets (R, 2C) with each stuck device's partner set to restore ΔG = G⁺ − G⁻.

        A stuck device holds 1/Ron (on) or 1/Roff (off) of its own; the partner's target is
        clipped to the partner's [1/Roff, 1/Ron].
        """
        shape = target.shape
        lo = np.broadcast_to(lo, target.size).reshape(shape)
        hi = np.broadcast_to(hi, target.size).reshape(shape)
        stuck_g = np.where(stuck_on.reshape(shape), hi, np.nan)
        stuck_g = np.where(stuck_off.reshape(shape), lo, stuck_g)
        out = target.copy()
        pos, neg = target[:, 0::2], target[:, 1::2]
        delta = pos - neg
        stuck_pos, stuck_neg = stuck_g[:, 0::2], stuck_g[:, 1::2]
        only_pos = ~np.isnan(stuck_pos) & np.isnan(stuck_neg)
        only_neg = np.isnan(stuck_pos) & ~np.isnan(stuck_neg)
        new_neg = np.clip(stuck_pos - delta, lo[:, 1::2], hi[:, 1::2])
        new_pos = np.clip(stuck_neg + delta, lo[:, 0::2], hi[:, 0::2])
        out[:, 1::2] = np.where(only_pos, new_neg, neg)
        out[:, 0::2] = np.where(only_neg, new_pos, pos)
        return out

    def _update_conductances(self) -> None:
        """Conductances, and what a read needs of them, from the device states."""
        g = self.devices.conductance(self.x).reshape(self.rows, 2 * self.cols)
        self.g_pos, self.g_neg = g[:, 0::2], g[:, 1::2]
        xbar = self.config.crossbar
        if xbar.r_line_ohm > 0:
            ir = IR_DROP_SOLVERS[xbar.ir_drop](g, xbar.r_line_ohm)
            self._dg = ir.transfer[:, 0::2] - ir.transfer[:, 1::2]
            self._source = ir.source
        else:
            self._dg = self.g_pos - self.g_neg
            self._source = None
        self._g_row_sum = g.sum(axis=1)

    def _refresh(self) -> None:
        """Recompute conductances from the states and drop the read path built from them (the
        ADC range is kept)."""
        self._update_conductances()
        self._read_path = None

    def _worst_case_range(self) -> FloatArray:
        """R_f·v_max·Σ_i |ΔG_ij| per column times ``adc_range_fraction``, at most the swing."""
        tia, adc = self.config.tia, self.config.adc
        worst = self.r_f_ohm * self.config.dac.dac_v_max * np.abs(self._dg).sum(axis=0)
        return np.minimum(worst * adc.adc_range_fraction, tia.tia_v_swing)

    def _initial_adc_range(self) -> FloatArray:
        """Full scale per column before any calibration: fixed, or the worst case."""
        tia, adc = self.config.tia, self.config.adc
        if adc.adc_range == "fixed":
            return np.full(self.cols, adc.adc_v_fs or tia.tia_v_swing)
        return self._worst_case_range()

    def reset_adc_range(self) -> None:
        """ADC full scales back to the uncalibrated range (fixed, or the worst case of the
        present conductances); :attr:`adc_calibrated` becomes False, the read path is
        rebuilt."""
        self.adc_v_fs = self._initial_adc_range()
        self.adc_calibrated = False
        self._read_path = None

    def calibrate_adc(
        self, codes: Sequence[FloatArray], percentile: float | None = None
    ) -> FloatArray:
        """Set each column's ADC full scale from the TIA outputs of calibration inputs.

        The calibration inputs' DAC codes (:meth:`accel.readpath.ReadPath.dac`, the tile's
        rows) are read noise-free through the programmed array (the IR-drop transfer
        matrix with line resistance) and the TIA: V_j = R_f·|Σ_i v_i·ΔG_ij|, clipped to the
        swing, every phase that is read (a two-phase input's second phase only for
        samples with a negative input on the tile's rows). Column j's full scale becomes the
        ``percentile``-th percentile of its V_j; a column whose percentile is 0 (never driven by the
        calibration set) keeps the worst case, so that it cannot saturate on every later
        nonzero read. The read path is rebuilt; the per-read costs do not change.

        Noise-free, so that the range reflects the signal the weights and inputs produce
        and calibration draws nothing from the read-noise generator (later reads see the
        same noise as without calibration). Nothing is charged to a ledger: like
        programming, it is done once, before inference.

        Parameters
        ----------
        codes : sequence of ndarray, shape (B_k, r)
            DAC codes of the calibration batch's reads, one array per phase; B_k >= 1 in
            total.
        percentile : float, optional
            In (0, 100]; default ``adc.adc_range_percentile``.

        Returns
        -------
        ndarray, shape (c,)
            The new full scales [V] (also :attr:`adc_v_fs`).
        """
        adc = self.config.adc
        if adc.adc_range != "percentile":
            raise ValueError(
                f"calibrate_adc needs adc_range='percentile', got adc_range={adc.adc_range!r}"
            )
        p = adc.adc_range_percentile if percentile is None else float(percentile)
        if not (math.isfinite(p) and 0 < p <= 100):
            raise ValueError(f"percentile must be in (0, 100], got {percentile}")
        to_volts = self._dac_step_v * self.r_f_ohm
        outputs = [
            np.abs(np.asarray(c, dtype=float) @ self._dg) * to_volts for c in codes if len(c)
        ]
        if not outputs:
            raise ValueError("calibrate_adc needs at least one calibration input")
        v = np.minimum(np.concatenate(outputs), self.config.tia.tia_v_swing)
        observed = np.percentile(v, p, axis=0)
        self.adc_v_fs = np.where(observed > 0, observed, self._worst_case_range())
        self.adc_calibrated = True
        self._read_path = None
        return self.adc_v_fs.copy()

    def _conversion(self) -> Conversion:
        cfg = self.config
        return Conversion(
            dac_step_v=self._dac_step_v,
            r_f_ohm=self.r_f_ohm,
            tia_v_swing=cfg.tia.tia_v_swing,
            adc_v_fs=self.adc_v_fs,
            adc_codes=cfg.adc.codes,
            dac_serial_bits=cfg.dac.reads_per_input if cfg.dac.dac_scheme == "bit_serial" else 0,
        )

    def block(self, *, noise: bool = True) -> TileBlock:
        """What a :class:`accel.readpath.ReadPath` needs of this tile's programming state
        (``noise=False``: both read-noise models off)."""
        cfg = self.config
        xbar, mapping = cfg.crossbar, cfg.mapping
        out_sigma_a = xbar.out_noise * cfg.dac.dac_v_max * (mapping.g_max_s - mapping.g_min_s)
        return TileBlock(
            self._dg,
            self.g_pos**2 + self.g_neg**2,
            self._g_row_sum,
            self._source,
            self._conversion(),
            xbar.read_sigma_c2c if noise else 0.0,
            out_sigma_a if noise else 0.0,
        )

    def _read_costs(self) -> tuple[FloatArray, FloatArray]:
        """Energy [J] and time [s] of one input phase's read by component, array left out.

        An input phase takes m = ``dac.reads_per_input`` array reads: m = 1 for a multi-bit
        DAC, one per bit for a bit-serial one. Each array read costs

        * DACs: one conversion per row (b-bit, or one-bit when bit-serial);
        * TIAs: static power over their on-time t_on = t_read + ``tia_time_s`` +
          s·t_conv, one per column, where s = ``serial_conversions`` is the number of
          conversions each shared ADC performs one after another (the TIAs hold their
          outputs until converted; see :mod:`accel.peripherals`);
        * ADCs: one conversion per column, s of them in series on each converter;

        and on the critical path, one after another: t_dac + t_read + ``tia_time_s`` +
        s·t_conv. Bit-serial reads add the digital shift-and-add: (m − 1) 32-bit adds per
        column, overlapping the next bit's read except for the last (one clock cycle).
        """
        cfg = self.config
        dac, tia, adc = cfg.dac, cfg.tia, cfg.adc
        t_read = cfg.crossbar.t_read_s
        m = dac.reads_per_input
        serial = adc.serial_conversions(cfg.crossbar.cols, self.cols)
        t_convert = serial * adc.time_per_conversion_s
        self.tia_on_s = t_read + tia.tia_time_s + t_convert
        energy = np.zeros(len(COMPONENTS))
        time = np.zeros(len(COMPONENTS))
        energy[_DAC] = m * self.rows * dac.energy_per_conversion_j
        energy[_TIA] = m * self.cols * tia.tia_power_w * self.tia_on_s
        energy[_ADC] = m * self.cols * adc.energy_per_conversion_j
        energy[_DIGITAL] = (m - 1) * self.cols * cfg.digital.add_int32_j
        time[_DAC], time[_ARRAY] = m * dac.dac_time_s, m * t_read
        time[_TIA], time[_ADC] = m * tia.tia_time_s, m * t_convert
        time[_DIGITAL] = cfg.digital.clock_s if m > 1 else 0.0
        return energy, time

    def effective_dg(self) -> FloatArray:
        """The differential conductance the read really applies, I = v @ this [S], (r, c).

        G⁺ − G⁻ of the stored devices, or with line resistance the pair difference of the
        network's transfer matrix.
        """
        return self._dg.copy()

    # -- reading -------------------------------------------------------------------------------

    def read(self, x_norm: ArrayLike, ledger: Ledger | None = None) -> TileRead:
        """Read the tile for a batch of normalised inputs and charge the ledger.

        Parameters
        ----------
        x_norm : array_like, shape (B, r)
            Inputs scaled into [−1, 1] (one row per sample, one column per word line);
            larger ones clip at the DAC and are counted as ``dac_clipped``.
        ledger : Ledger, optional
            Charged with the dac, array, tia and adc energy and the event counters.

        Returns
        -------
        TileRead
            Currents after the ADC [A], the number of array reads, and their critical-path
            time by component.
        """
        x = np.array(x_norm, dtype=self.config.dtype)
        if x.ndim != 2 or x.shape[1] != self.rows:
            raise ValueError(f"x_norm must have shape (B, {self.rows}), got {x.shape}")
        clipped = count_clipped(x)
        if clipped:
            np.clip(x, -1.0, 1.0, out=x)
        path = self.read_path
        raw = path.read(x)
        reads = int(raw.reads[0])
        current = raw.codes[0] * self.unit_a.astype(x.dtype)
        if self.config.crossbar.read_disturb:
            self.disturb(path.blocks(raw.dac_codes)[0])
        if ledger is not None:
            m = self.config.dac.reads_per_input
            events = (
                m * reads,
                m * reads * self.rows,
                m * reads * self.cols,
                reads * self.cols,
                clipped,
                raw.tia_saturated,
                raw.adc_saturated,
            )
            energy, no_time = reads * self.read_energy_j, np.zeros(len(COMPONENTS))
            ledger.add_read(energy, no_time, events, raw.energy_j, self.take_disturbed())
        times = reads * self.read_time_s
        time_s = {c: float(times[_INDEX[c]]) for c in ("dac", "array", "tia", "adc", "digital")}
        return TileRead(current, reads, time_s)

    def disturb(self, codes: FloatArray) -> bool:
        """Apply the read disturb of the DAC codes read, (B', r) (all phases of a read, one
        after another); return whether any device moved."""
        return self._disturb(np.asarray(codes, dtype=float) * self._dac_step_v)

    def _disturb(self, v: FloatArray) -> bool:
        """Move the states of devices read above threshold (first order over the batch)."""
        if not np.any(np.abs(v).max(axis=0) > self.devices.v_th_v.min()):
            return False
        # Each device (i, physical column) sees its row's voltage.
        v_dev = np.repeat(v, 2 * self.cols, axis=1)  # (B, r·2c), row-major like self.x
        rate = state_rate(self.devices, self.x, v_dev)
        dx = rate.sum(axis=0) * self.config.crossbar.t_read_s
        dx[self.stuck.ravel()] = 0.0
        moved = int(np.count_nonzero(dx))
        if moved:
            self.x = np.clip(self.x + dx, 0.0, 1.0)
            self._refresh()
            self._disturbed += moved
        return bool(moved)

    def take_disturbed(self) -> int:
        """Devices moved by read disturb since the last call (and reset the count)."""
        moved, self._disturbed = self._disturbed, 0
        return moved


def _residual(
    target: FloatArray,
    stuck_on: NDArray[np.bool_],
    stuck_off: NDArray[np.bool_],
    lo: FloatArray,
    hi: FloatArray,
) -> FloatArray:
    """ΔG_stored − ΔG_target [S] per pair, (r, c), of targets (r, 2c) programmed
    fault-aware onto devices with these faults and ranges [lo, hi] (each (r, 2c)): a stuck
    device holds its bound, its healthy partner is compensated (:meth:`AnalogTile._compensate`)
    and every healthy device clipped to its range."""
    lo = np.broadcast_to(np.ravel(lo), target.size).reshape(target.shape)
    hi = np.broadcast_to(np.ravel(hi), target.size).reshape(target.shape)
    stuck_on, stuck_off = stuck_on.reshape(target.shape), stuck_off.reshape(target.shape)
    comp = AnalogTile._compensate(target, stuck_on, stuck_off, lo.ravel(), hi.ravel())
    stored = np.where(stuck_on, hi, np.where(stuck_off, lo, np.clip(comp, lo, hi)))
    return (stored[:, 0::2] - stored[:, 1::2]) - (target[:, 0::2] - target[:, 1::2])


_INDEX = {c: k for k, c in enumerate(COMPONENTS)}
_DAC, _ARRAY, _TIA, _ADC, _DIGITAL = (_INDEX[c] for c in ("dac", "array", "tia", "adc", "digital"))
