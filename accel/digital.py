"""Digital energy per operation, and the digital platforms the accelerator is compared with.

Both sides of the comparison are modelled the same way: operation counts of the same network
times sourced energies per operation, and a modelled critical path; host wall time is never
compared with modelled time (:func:`measure_wall_time` exists to report the simulator's own
cost, apart).

Energies per operation at 45 nm, 0.9 V, from Horowitz [1]:

=========================== ========== ====================================================
operation                   energy     used as
=========================== ========== ====================================================
32-bit float add            0.9 pJ     ``DigitalConfig.add_fp32_j``
32-bit float multiply       3.7 pJ     ``DigitalConfig.mult_fp32_j``
32-bit float MAC            4.6 pJ     multiply + add
8-bit integer MAC           0.23 pJ    8-bit multiply 0.2 pJ + 8-bit add 0.03 pJ
32-bit integer add          0.1 pJ     ``DigitalConfig.add_int32_j``
SRAM read, 8 KB / 32 KB / 1 MB  10 / 20 / 100 pJ per 64 bits: 5 / 10 / 50 pJ per 32-bit word
DRAM read                   1.3–2.6 nJ per 64 bits: 640 pJ per 32-bit word (the low end)
instruction overhead        ~70 pJ     fetch, decode, register file of one instruction on a
                                       simple in-order core (the breakdown in [1])
=========================== ========== ====================================================

:class:`DigitalConfig` holds the figures the accelerator's *own* digital unit uses (input
scaling, partial-sum adds, rescaling, activations, buffer traffic). :class:`DigitalPlatform`
is a whole digital processor running the same MLP; :data:`PLATFORMS` names three:

``npu_int8`` (default)
    An edge NPU MAC array at int8 beside a flight-controller core, weights in on-chip SRAM:
    the configuration of Arm's Ethos-U55 (up to 256 int8 MACs per cycle) [2] driven by a
    Cortex-M55 host. This is the strongest realistic digital competitor of an inference
    accelerator on a UAV, and the fair one: comparing an analog accelerator with a
    general-purpose core would mix "accelerator vs core" into "analog vs digital".
``mcu_fp32``
    The flight controller's own core running the network in fp32 from its on-chip SRAM:
    an STM32H743-class Cortex-M7 at 480 MHz with 1 MB of SRAM [3] (the FMU processor of
    Pixhawk-class autopilots). Each MAC costs the arithmetic plus the overhead of the
    instructions that issue it.
``fp32_dram``
    A worst case: fp32 arithmetic with every weight re-read from DRAM on every inference, as
    a processor without room for the weights would. The bundled policy's weights fit on
    chip, so for it this is a strawman.

Energy of one inference: E = MACs·E_MAC + weight words·E_word(where the weights fit) + I/O
words·E_buffer, with the activation traffic (:func:`io_words`) charged identically on the
accelerator's side. Latency: per layer, a roofline max(MACs_l / (MACs per cycle·f),
bytes_l / weight bandwidth), plus the I/O words over the activation bus; no invocation or
driver overhead (optimistic for the digital side).

References
----------
.. [1] M. Horowitz, "1.1 Computing's energy problem (and what we can do about it)",
       ISSCC 2014, pp. 10–14, doi:10.1109/ISSCC.2014.6757323.
.. [2] Arm Ltd., "Arm Ethos-U55 NPU Technical Reference Manual" (102420): configurable
       32–256 8-bit MACs per cycle, weights streamed from SRAM or flash over AXI.
.. [3] STMicroelectronics, "STM32H742xI/G STM32H743xI/G datasheet" (DS12110): Arm
       Cortex-M7 with double-precision FPU up to 480 MHz, 1 MB of RAM.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from memcosim.checks import NONNEGATIVE, POSITIVE, check

#: Arithmetic precisions of a platform, and the bytes one value takes.
PRECISION_BYTES = {"fp32": 4, "int8": 1}
#: Horowitz's arithmetic energy of one MAC by precision [1] [J]: fp32 multiply 3.7 pJ + add
#: 0.9 pJ; int8 multiply 0.2 pJ + add 0.03 pJ.
MAC_J = {"fp32": 4.6e-12, "int8": 0.23e-12}
#: Where a platform's weights live: chosen by footprint, or forced.
WEIGHT_MEMORIES = ("auto", "sram", "dram")
#: Horowitz's SRAM read energies [1] per 32-bit word, by array capacity [bytes → J].
SRAM_WORD_J_BY_CAPACITY = {8 * 1024: 5e-12, 32 * 1024: 10e-12, 1024 * 1024: 50e-12}
#: Horowitz's DRAM read energy [1] per 32-bit word [J] (1.3 nJ per 64 bits, halved).
DRAM_WORD_J = 640e-12
WORD_BYTES = 4


def sram_word_j(footprint_bytes: float) -> tuple[str, float]:
    """The smallest of Horowitz's SRAM arrays that holds ``footprint_bytes``, and its read
    energy per 32-bit word [J]; ``("dram", 640 pJ)`` past 1 MB.

    >>> sram_word_j(25_798)
    ('sram_32kb', 1e-11)
    """
    for capacity, energy in SRAM_WORD_J_BY_CAPACITY.items():
        if footprint_bytes <= capacity:
            return f"sram_{capacity // 1024}kb", energy
    return "dram", DRAM_WORD_J


@dataclass(frozen=True)
class DigitalConfig:
    """Energy per operation [J], clock and buffer bus of the accelerator's digital unit.

    Defaults: Horowitz [1], 45 nm.

    Attributes
    ----------
    add_fp32_j, mult_fp32_j : float
        32-bit float add and multiply [J]: 0.9, 3.7 pJ [1].
    add_int32_j : float
        32-bit integer add [J]: 0.1 pJ [1] (partial-sum adds of ADC codes).
    sram_word_j : float
        Read or write of one 32-bit word of the activation buffer [J]: 5 pJ, an 8 KB SRAM
        [1] (the largest activation vector of the networks here is 331 words).
    clock_s : float
        One digital clock period [s]. Default 1 ns (1 GHz): an assumption, a round figure
        for logic at the 45 nm node of these energies.
    bus_bytes_per_cycle : int
        Width of the activation buffer's port [bytes per clock]: 16, a 128-bit bus (an
        assumption, the width of one AXI beat of the NPU of [2]); inputs, activations and
        outputs move at this rate on both sides of the comparison.
    """

    add_fp32_j: float = 0.9e-12
    mult_fp32_j: float = 3.7e-12
    add_int32_j: float = 0.1e-12
    sram_word_j: float = 5e-12
    clock_s: float = 1e-9
    bus_bytes_per_cycle: int = 16

    def __post_init__(self) -> None:
        for name in ("add_fp32_j", "mult_fp32_j", "add_int32_j", "sram_word_j"):
            check(name, getattr(self, name), NONNEGATIVE)
        check("clock_s", self.clock_s, POSITIVE)
        width = self.bus_bytes_per_cycle
        if int(width) != width or width < 1:
            raise ValueError(f"bus_bytes_per_cycle must be an integer >= 1, got {width}")

    def buffer_time_s(self, words: float, bytes_per_value: int = WORD_BYTES) -> float:
        """Time to move ``words`` values of ``bytes_per_value`` over the buffer bus [s]."""
        return math.ceil(words * bytes_per_value / self.bus_bytes_per_cycle) * self.clock_s


def io_words(layer_sizes: Sequence[int]) -> int:
    """Activation-buffer accesses of one inference [values]: the n_in inputs read, the n_out
    outputs written, and every hidden value written once and read once.

    Both sides of the comparison charge exactly these (the accelerator in
    :class:`accel.network.MemristiveMLP`, the platforms in :func:`digital_baseline`).

    >>> io_words([331, 64, 64, 6])
    593
    """
    sizes = list(layer_sizes)
    return sizes[0] + sizes[-1] + 2 * sum(sizes[1:-1])


@dataclass(frozen=True)
class DigitalPlatform:
    """A digital processor that runs an MLP: arithmetic, memories and throughput.

    Attributes
    ----------
    name : str
        Key in :data:`PLATFORMS`.
    description : str
        What it stands for, one line.
    precision : str
        ``"fp32"`` or ``"int8"`` (weights and activations).
    mac_j : float
        Arithmetic energy of one MAC at that precision [J] [1].
    overhead_j_per_mac : float
        Instruction overhead per MAC [J]: 0 for a MAC array fed by a dataflow controller;
        instructions per MAC × ~70 pJ [1] for a core that issues each MAC.
    macs_per_cycle : int
        Peak MACs per clock [-].
    clock_hz : float
        Clock frequency [Hz].
    sram_bytes : int
        On-chip SRAM available to the weights [bytes]; weights that do not fit come from
        DRAM.
    weight_bytes_per_cycle : float
        Weight bandwidth from SRAM [bytes per clock].
    dram_bytes_per_s : float
        Weight bandwidth from DRAM [bytes/s].
    weight_memory : str
        ``"auto"`` (by footprint), or ``"sram"`` / ``"dram"`` forced.
    source : str
        Where the figures come from.
    """

    name: str
    description: str
    precision: str
    mac_j: float
    overhead_j_per_mac: float
    macs_per_cycle: int
    clock_hz: float
    sram_bytes: int
    weight_bytes_per_cycle: float
    dram_bytes_per_s: float
    weight_memory: str = "auto"
    source: str = ""

    def __post_init__(self) -> None:
        if self.precision not in PRECISION_BYTES:
            raise ValueError(
                f"precision must be one of {tuple(PRECISION_BYTES)}, got {self.precision!r}"
            )
        if self.weight_memory not in WEIGHT_MEMORIES:
            raise ValueError(
                f"weight_memory must be one of {WEIGHT_MEMORIES}, got {self.weight_memory!r}"
            )
        for name in ("mac_j", "overhead_j_per_mac"):
            check(name, getattr(self, name), NONNEGATIVE)
        for name in (
            "macs_per_cycle",
            "clock_hz",
            "sram_bytes",
            "weight_bytes_per_cycle",
            "dram_bytes_per_s",
        ):
            check(name, getattr(self, name), POSITIVE)

    @property
    def bytes_per_value(self) -> int:
        """Bytes of one weight or activation [bytes]."""
        return PRECISION_BYTES[self.precision]

    def weight_store(self, footprint_bytes: float) -> tuple[str, float]:
        """Where weights of ``footprint_bytes`` are read from, and the energy per 32-bit word
        [J]: the smallest Horowitz SRAM array that holds them when they fit the platform's
        SRAM (or ``weight_memory="sram"``), else DRAM."""
        fits = footprint_bytes <= self.sram_bytes
        if self.weight_memory == "dram" or (self.weight_memory == "auto" and not fits):
            return "dram", DRAM_WORD_J
        return sram_word_j(footprint_bytes)


#: The named platforms (see the module docstring for the argument behind each).
PLATFORMS: dict[str, DigitalPlatform] = {
    "npu_int8": DigitalPlatform(
        name="npu_int8",
        description="edge NPU MAC array, int8, weights in on-chip SRAM (Ethos-U55 class)",
        precision="int8",
        mac_j=MAC_J["int8"],
        overhead_j_per_mac=0.0,  # a dataflow MAC array issues no instruction per MAC
        macs_per_cycle=256,  # Ethos-U55's largest configuration [2]
        clock_hz=500e6,  # an assumption: a typical NPU clock of Cortex-M55 systems
        sram_bytes=1024 * 1024,  # an assumption: 1 MB of system SRAM for the NPU
        weight_bytes_per_cycle=8,  # one 64-bit AXI port for weights [2]
        dram_bytes_per_s=3.2e9,  # an assumption: LPDDR4 x16 at 1600 MT/s
        source="Horowitz ISSCC 2014 energies; Arm Ethos-U55 TRM throughput",
    ),
    "mcu_fp32": DigitalPlatform(
        name="mcu_fp32",
        description="flight-controller core, fp32, weights in on-chip SRAM (STM32H7 class)",
        precision="fp32",
        mac_j=MAC_J["fp32"],
        # Two instructions per MAC (load a weight, fused multiply-add with the activation
        # held in a register) at ~70 pJ of overhead each [1]: an assumption of the loop.
        overhead_j_per_mac=2 * 70e-12,
        macs_per_cycle=1,  # one single-precision FMA per cycle on Cortex-M7 [3]
        clock_hz=480e6,  # STM32H743 [3]
        sram_bytes=1024 * 1024,  # STM32H743's 1 MB of RAM [3]
        weight_bytes_per_cycle=8,  # the M7's 64-bit AXI/TCM data path
        dram_bytes_per_s=0.4e9,  # an assumption: external SDRAM over the FMC
        source="Horowitz ISSCC 2014 energies; STM32H743 datasheet clock and memory",
    ),
    "fp32_dram": DigitalPlatform(
        name="fp32_dram",
        description="worst case: fp32, every weight re-read from DRAM each inference",
        precision="fp32",
        mac_j=MAC_J["fp32"],
        overhead_j_per_mac=0.0,
        macs_per_cycle=1,
        clock_hz=1e9,  # the 1 GHz digital clock of DigitalConfig
        sram_bytes=1,
        weight_bytes_per_cycle=8,
        dram_bytes_per_s=12.8e9,  # an assumption: one LPDDR4 x32 channel at 3200 MT/s
        weight_memory="dram",
        source="Horowitz ISSCC 2014 energies (DRAM 640 pJ per 32-bit word)",
    ),
}
#: The platform a scenario compares with unless it names another.
DEFAULT_PLATFORM = "npu_int8"


def get_platform(platform: str | DigitalPlatform) -> DigitalPlatform:
    """A platform by name (a key of :data:`PLATFORMS`), or the one given."""
    if isinstance(platform, DigitalPlatform):
        return platform
    try:
        return PLATFORMS[platform]
    except KeyError:
        raise ValueError(f"platform must be one of {sorted(PLATFORMS)}, got {platform!r}") from None


@dataclass(frozen=True)
class DigitalBaseline:
    """One inference of an MLP on a digital platform: modelled energy and latency.

    Attributes
    ----------
    platform : DigitalPlatform
    layer_sizes : tuple of int
        n_in, hidden sizes, n_out.
    batch : int
        Inferences sharing one read of the weights.
    macs : int
        Multiply-accumulates per inference, Σ_l (n_l + 1)·n_{l+1} (a bias is one MAC).
    weight_memory : str
        Where the weights were read from (``sram_8kb``, ``sram_32kb``, ``sram_1024kb``,
        ``dram``).
    weight_words, activation_words : float
        32-bit words of weights (amortised over ``batch``) and of activation-buffer traffic
        (:func:`io_words`) per inference.
    energy_j : dict
        Per inference [J]: ``compute`` (arithmetic), ``overhead`` (instructions),
        ``weights``, ``activations``, ``total``.
    latency_s : dict
        Per inference [s]: ``layers`` (the roofline of every layer), ``activations`` (buffer
        traffic), ``total``.
    """

    platform: DigitalPlatform
    layer_sizes: tuple[int, ...]
    batch: int
    macs: int
    weight_memory: str
    weight_words: float
    activation_words: float
    energy_j: dict[str, float]
    latency_s: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        """The summary.json form: platform, precision, weight memory, modelled figures."""
        return {
            "platform": self.platform.name,
            "description": self.platform.description,
            "precision": self.platform.precision,
            "weight_memory": self.weight_memory,
            "energy_per_inference_j": self.energy_j["total"],
            "latency_per_inference_s": self.latency_s["total"],
            "energy_j": dict(self.energy_j),
            "latency_s": dict(self.latency_s),
            "macs": self.macs,
            "layer_sizes": list(self.layer_sizes),
            "batch": self.batch,
            "assumptions": asdict(self.platform),
            "modelled": True,
        }


def digital_baseline(
    layer_sizes: Sequence[int],
    platform: str | DigitalPlatform = DEFAULT_PLATFORM,
    *,
    batch: int = 1,
    buffer: DigitalConfig | None = None,
) -> DigitalBaseline:
    """Modelled energy and latency of one inference of a fully connected network.

    E = MACs·(E_MAC + E_overhead) + W·E_word/batch + A·E_buffer, with W the weight words
    (MACs × bytes per value / 4), E_word by where the weights fit
    (:meth:`DigitalPlatform.weight_store`), A the activation-buffer words (:func:`io_words`
    values packed at the platform's precision) and E_buffer the buffer's energy per word
    (``buffer.sram_word_j``, the same as the accelerator's).

    t = Σ_l max(MACs_l / (MACs per cycle·f), weight bytes_l / (bandwidth·batch)) + the
    buffer traffic over ``buffer``'s bus (the same bus the accelerator's inputs use).

    Parameters
    ----------
    layer_sizes : sequence of int, length >= 2
        n_in, hidden sizes..., n_out.
    platform : str or DigitalPlatform
        A key of :data:`PLATFORMS` or a platform; default :data:`DEFAULT_PLATFORM`.
    batch : int
        Inferences that share one read of the weights (>= 1).
    buffer : DigitalConfig, optional
        The activation buffer (energy per word, bus width, clock); default
        :class:`DigitalConfig`, as on the accelerator.

    Examples
    --------
    >>> b = digital_baseline([331, 64, 64, 6], "npu_int8")
    >>> b.macs, b.weight_memory
    (25798, 'sram_32kb')
    >>> round(b.energy_j["total"] * 1e9, 1)  # nJ
    71.2
    """
    p = get_platform(platform)
    buffer = buffer or DigitalConfig()
    sizes = tuple(int(n) for n in layer_sizes)
    if len(sizes) < 2 or any(n < 1 for n in sizes):
        raise ValueError(f"layer_sizes must be >= 2 positive integers, got {list(layer_sizes)}")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    layer_macs = [(a + 1) * b for a, b in itertools.pairwise(sizes)]
    macs = sum(layer_macs)
    value_bytes = p.bytes_per_value
    memory, word_j = p.weight_store(macs * value_bytes)
    weight_words = macs * value_bytes / WORD_BYTES / batch
    io = io_words(sizes)
    activation_words = io * value_bytes / WORD_BYTES
    energy = {
        "compute": macs * p.mac_j,
        "overhead": macs * p.overhead_j_per_mac,
        "weights": weight_words * word_j,
        "activations": activation_words * buffer.sram_word_j,
    }
    energy["total"] = sum(energy.values())
    bandwidth = p.dram_bytes_per_s if memory == "dram" else p.weight_bytes_per_cycle * p.clock_hz
    layers = sum(
        max(m / (p.macs_per_cycle * p.clock_hz), m * value_bytes / (bandwidth * batch))
        for m in layer_macs
    )
    latency = {"layers": layers, "activations": buffer.buffer_time_s(io, value_bytes)}
    latency["total"] = latency["layers"] + latency["activations"]
    return DigitalBaseline(
        p, sizes, batch, macs, memory, weight_words, activation_words, energy, latency
    )


def measure_wall_time(
    model: Any, n_in: int, *, batch: int = 1, repeats: int = 200, seed: int = 0
) -> float:
    """Measured wall time per inference [s] of a torch ``model`` on this CPU.

    The simulator's own cost, never a figure of the modelled hardware. Runs ``model`` on a
    seeded random input of shape (batch, n_in) under ``torch.no_grad()``, a few warm-up calls
    first, then ``repeats`` timed calls; returns the median call time divided by ``batch``.
    """
    import torch

    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, n_in, generator=generator)
    times = np.empty(repeats)
    with torch.no_grad():
        for _ in range(min(10, repeats)):
            model(x)
        for k in range(repeats):
            start = time.perf_counter()
            model(x)
            times[k] = time.perf_counter() - start
    return float(np.median(times)) / batch
