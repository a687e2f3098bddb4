"""Benchmark: circuit-level batched inference of a 200→128→128→6 MLP on memristive tiles.

Measures, in one run on this machine, with 8-bit DACs and ADCs, 64 programmable conductance
levels and 2 % read noise on (128×128 tiles: every layer needs two row blocks, six tiles):

* inferences per second of :class:`accel.network.MemristiveMLP` at batch 1 and batch 1024,
  with the read path in float32 and in float64 (``TileConfig.dtype``), under the ``exact``
  (per-cell) read-noise model, and in float32 under the ``output`` model (``out_noise``, 2 %
  per output: aihwkit's model) — key ``b{B}_output_noise_ratio_vs_torch``;
* the ratio of each time to torch's float32 forward of the same weights at the same batch,
  and the goals of issue #15 as ratios: batch 1024 exact ≤ 4.5× torch and ≤ 0.7× aihwkit,
  batch 1024 ``output`` ≤ 3× torch, batch 1 ≤ 2.5× torch;
* the floor of the exact read-noise model in float32, in its three parts, each timed alone
  as a ratio to torch: per layer, the batched signal product, the variance product (per-cell
  noise) and one Gaussian draw per output (:mod:`accel.normals`). Signal and draws alone are
  the least that a read with one independent Gaussian per output costs done this way,
  whatever variance its noise model gives each output;
* the ratio to IBM aihwkit's ``AnalogLinear`` layers with ``TorchInferenceRPUConfig`` (8-bit
  input and output resolution, 2 % output noise per read — its torch tile has no
  conductance-proportional read noise) when aihwkit is installed — an optional,
  benchmark-only dependency (``pip install scikit-learn protobuf requests && pip install
  --no-deps aihwkit==1.1.0``: its 1.1.0 wheel works beside torch 2.13 with the torch tile
  only); without it that row is skipped with a message;
* microseconds per forward of the co-simulation's network shape, 331→64→64→6 on five tiles
  with 8-bit converters and 1 % read noise, at batch 1 and 3 (the goal: at most the
  environment's own per-step time in ``bench_cosim``'s breakdown, which this benchmark does
  not measure);
* the compiled small-batch read (:mod:`accel.readkernel`) against the large-batch path (the
  stacked products between compiled passes) of the same 128→128 layer at batch 1 to 64
  (``kernel_speedup_b{B}``, large-batch time over kernel time: where it falls below 1 is the
  crossover ``SMALL_BATCH`` must stay under);
* the compiled passes around the BLAS products at batch 1024 (:mod:`accel.readkernel`)
  against numpy's element-wise passes over the same products (``fused_speedup_b1024``:
  stacked time over fused time for the float32 ``exact`` forward, and
  ``fused_speedup_b1024_output_noise`` for the ``output`` one);
* the ledger's energy and latency per inference beside the digital baseline's.

Both numpy (OpenBLAS) and torch are held to one thread, so the ratios compare like with like
on this 2-core machine, and the contenders are timed in interleaved rounds, so a change of
load during the run affects them alike.

    python benchmarks/bench_crossbar.py [--quick] [--json PATH] [--clock {wall,cpu}]
"""

from __future__ import annotations

import os

# One BLAS thread, as torch below: both sides of each ratio run on one core.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import itertools
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn

from accel.crossbar import TileConfig, TiledCrossbar
from accel.digital import measure_wall_time
from accel.mapping import MappingConfig
from accel.network import MemristiveMLP
from accel.normals import fill_normals
from accel.readkernel import EXACT_STREAM
from memcosim.outputs import write_benchmark_json
from memcosim.provenance import cpu_model

SIZES = (200, 128, 128, 6)
READ_NOISE = 0.02
COSIM_SIZES = (331, 64, 64, 6)
COSIM_READ_NOISE = 0.01
DTYPES = ("float32", "float64")


#: Clocks of ``--clock``: wall time, or this process's CPU time (user + system), which a
#: shared machine's other processes do not inflate by preempting long calls more often
#: than short ones.
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
CLOCK = CLOCKS["wall"]


def timed(fns: dict[str, Callable[[], Any]], rounds: int, calls: int) -> dict[str, float]:
    """Time per call [s] of each ``fns[name]()`` on :data:`CLOCK`: the median over
    ``rounds`` rounds, in each of which every function is warmed by one call and then timed
    over ``calls`` back-to-back calls — warm caches for each, and the same machine load for
    all."""
    times = {name: np.empty(rounds) for name in fns}
    for k in range(rounds):
        for name, fn in fns.items():
            fn()
            start = CLOCK()
            for _ in range(calls):
                fn()
            times[name][k] = (CLOCK() - start) / calls
    return {name: float(np.median(t)) for name, t in times.items()}


def build_model(seed: int) -> nn.Sequential:
    torch.manual_seed(seed)
    layers: list[nn.Module] = []
    for k, (a, b) in enumerate(itertools.pairwise(SIZES)):
        layers.append(nn.Linear(a, b))
        if k < len(SIZES) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers).eval()


FLOOR_PARTS = {
    "signal": "Σ c·M, one batched product per layer",
    "variance": "Σ c²·Q, one batched product per layer",
    "normals": "one N(0, 1) per output (accel.normals)",
}
#: Issue #15's goals: (figure key, at most).
GOALS = {
    "b1024_float32_ratio_vs_torch": 4.5,
    "b1024_float32_ratio_vs_aihwkit": 0.7,
    "b1024_output_noise_ratio_vs_torch": 3.0,
    "b1_float32_ratio_vs_torch": 2.5,
}


def exact_noise_floor(net: MemristiveMLP, batch: int) -> dict[str, Callable[[], None]]:
    """The arithmetic no exact per-cell read-noise model can skip, for every layer of ``net``
    at ``batch``, as three calls timed apart (:mod:`accel.readpath`'s equations): ``signal``
    a = c·M and ``variance`` Σ c²·Q over the layer's tile stack into kept buffers, and
    ``normals``, one N(0, 1) per output (:func:`accel.normals.fill_normals`, the read's own
    generator, into a buffer) — no converters, clipping, ledger or ReLU."""
    rng = np.random.default_rng(0)
    signal, variance, normals = [], [], []
    for layer in net.layers:
        path = layer.read_path
        x = rng.uniform(-1, 1, (batch, path.n_rows)).astype(path.dtype)
        codes = [c.copy() for c in path.dac(x)[0]]
        out = np.empty((path.n_blocks, batch, path.n_out), dtype=path.dtype)
        signal.append((path, codes, path.signal, out))
        variance.append((path, [c * c for c in codes], path.variance, out.copy()))
        normals.append(np.empty(out.shape, dtype=np.float32))

    def products(work: list[tuple[Any, list, Any, np.ndarray]]) -> Callable[[], None]:
        def run() -> None:
            for path, x, m, out in work:
                path.product(x, m, out)

        return run

    def draws() -> None:
        for n, z in enumerate(normals):
            fill_normals(z, n, 1, EXACT_STREAM)

    return {"signal": products(signal), "variance": products(variance), "normals": draws}


def aihwkit_model(model: nn.Sequential) -> tuple[Any, str]:
    """The same network as aihwkit analog layers, or (None, why not)."""
    try:
        import aihwkit
        from aihwkit.nn.conversion import convert_to_analog
        from aihwkit.simulator.configs import TorchInferenceRPUConfig
    except ImportError as exc:
        return None, f"aihwkit not installed ({exc.name}): row skipped"
    try:
        rpu = TorchInferenceRPUConfig()
        rpu.forward.inp_res = 1 / (2**8 - 2)  # 8-bit DAC
        rpu.forward.out_res = 1 / (2**8 - 2)  # 8-bit ADC
        # The torch tile has no conductance-proportional read noise (forward.w_noise): its
        # per-read noise is Gaussian per output, relative to the output bound.
        rpu.forward.out_noise = READ_NOISE
        rpu.mapping.max_input_size = 128
        rpu.mapping.max_output_size = 128
        analog = convert_to_analog(model, rpu)
        analog.eval()
        return analog, f"aihwkit {aihwkit.__version__}, TorchInferenceRPUConfig"
    except Exception as exc:  # an API difference in another aihwkit version
        return None, f"aihwkit present but not usable here ({type(exc).__name__}: {exc})"


def cosim_step(figures: dict[str, Any], repeats: tuple[int, int]) -> None:
    """µs per forward of the co-simulation's network shape at batch 1 and 3."""
    sizes = "→".join(map(str, COSIM_SIZES))
    torch.manual_seed(0)
    layers: list[nn.Module] = []
    for k, (a, b) in enumerate(itertools.pairwise(COSIM_SIZES)):
        layers += [nn.Linear(a, b)] + ([nn.ReLU()] if k < len(COSIM_SIZES) - 2 else [])
    config = TileConfig().with_crossbar(read_sigma_c2c=COSIM_READ_NOISE)
    net = MemristiveMLP(nn.Sequential(*layers), config, seed=0)
    print(f"co-simulation network {sizes} on {net.n_tiles} tiles (8-bit, 1 % read noise):")
    rng = np.random.default_rng(1)
    for batch in (1, 3):
        x = rng.uniform(-1, 1, (batch, COSIM_SIZES[0]))
        t_mem = timed({"memcosim": lambda x=x: net.forward(x)}, *repeats)["memcosim"]
        figures[f"cosim_b{batch}_us_per_forward"] = t_mem * 1e6
        print(f"  batch {batch}: {t_mem * 1e6:8.1f} µs per forward")


#: Batch sizes at which the small-batch kernel is timed against the stacked products.
KERNEL_BATCHES = (1, 4, 8, 16, 32, 64)


def kernel_crossover(figures: dict[str, Any], repeats: tuple[int, int]) -> None:
    """The compiled small-batch read (:mod:`accel.readkernel`) against the large-batch path
    (stacked products between compiled passes) of the same layer, per batch size: the ratio
    stacked/kernel (> 1: the kernel is faster), which :data:`accel.readkernel.SMALL_BATCH`
    must stay below the crossover of."""
    from accel import readkernel, readpath

    rng = np.random.default_rng(3)
    w, b = rng.uniform(-1, 1, (128, 128)), rng.uniform(-1, 1, 128)
    config = TileConfig(mapping=MappingConfig(levels=64), dtype="float32").with_crossbar(
        read_sigma_c2c=READ_NOISE
    )
    layer = TiledCrossbar(w, b, config, rng=np.random.default_rng(0))
    print(f"small-batch kernel against the large-batch path, one 128→128 layer "
          f"(SMALL_BATCH = {readkernel.SMALL_BATCH}):")  # fmt: skip
    try:
        for batch in KERNEL_BATCHES:
            x = rng.uniform(0, 1, (batch, 128))
            times = {}
            for name, largest in (("kernel", batch), ("stacked", -1)):
                readpath.SMALL_BATCH = largest
                times[name] = timed({name: lambda x=x: layer.matvec(x)}, *repeats)[name]
            ratio = times["stacked"] / times["kernel"]
            figures[f"kernel_speedup_b{batch}"] = ratio
            print(f"  batch {batch:3d}: kernel {times['kernel'] * 1e6:8.1f} µs, stacked "
                  f"{times['stacked'] * 1e6:8.1f} µs → stacked/kernel = {ratio:.2f}×")  # fmt: skip
    finally:
        readpath.SMALL_BATCH = readkernel.SMALL_BATCH


def fused_passes(
    figures: dict[str, Any], nets: dict[str, MemristiveMLP], repeats: tuple[int, int]
) -> None:
    """Batch 1024 through the compiled passes (``accel.readpath.FUSED``) against the same
    forward through numpy's element-wise passes, per network: stacked time over fused
    time."""
    from accel import readpath

    x = np.random.default_rng(4).uniform(-1, 1, (1024, SIZES[0]))

    def forward(net: MemristiveMLP, fused: bool) -> None:
        readpath.FUSED = fused
        try:
            net.forward(x)
        finally:
            readpath.FUSED = True

    print("compiled passes against numpy's element-wise passes, batch 1024:")
    for key, net in nets.items():
        paths = {"fused": True, "stacked": False}
        times = timed({p: lambda f=f, net=net: forward(net, f) for p, f in paths.items()}, *repeats)
        ratio = times["stacked"] / times["fused"]
        figures[key] = ratio
        print(f"  {key}: fused {times['fused'] * 1e3:.3f} ms, stacked "
              f"{times['stacked'] * 1e3:.3f} ms → stacked/fused = {ratio:.2f}×")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--json", help="write the figures as a benchmark record (JSON)")
    parser.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="wall",
        help="time calls by wall clock (default) or by this process's CPU time (for a "
        "shared, loaded machine)",
    )
    args = parser.parse_args()
    global CLOCK
    CLOCK = CLOCKS[args.clock]
    # (rounds, calls per round) at batch 1 and at batch 1024
    repeats_small, repeats_large = ((5, 4), (3, 1)) if args.quick else ((30, 20), (10, 3))
    torch.set_num_threads(1)

    model = build_model(2026)
    nets = {}
    figures: dict[str, Any] = {}
    for dtype in DTYPES:
        config = TileConfig(mapping=MappingConfig(levels=64), dtype=dtype).with_crossbar(
            read_sigma_c2c=READ_NOISE
        )
        start = time.perf_counter()
        nets[dtype] = MemristiveMLP(model, config, seed=2026)
        figures[f"{dtype}_program_time_s"] = time.perf_counter() - start
    output_config = TileConfig(mapping=MappingConfig(levels=64), dtype="float32")
    output_net = MemristiveMLP(model, output_config.with_crossbar(out_noise=READ_NOISE), seed=2026)
    figures["tiles"] = nets["float64"].n_tiles
    figures["cpu_model"] = cpu_model()
    figures["clock"] = args.clock
    analog, aihwkit_status = aihwkit_model(model)
    print(f"CPU: {figures['cpu_model']} (absolute figures are this CPU's; ratios travel)")
    print(f"MLP {'→'.join(map(str, SIZES))} on {figures['tiles']} tiles of 128×128 pairs")
    print("  8-bit DAC/ADC, 64 conductance levels, 2 % read noise; torch threads = 1")

    rng = np.random.default_rng(0)
    for batch, repeats in ((1, repeats_small), (1024, repeats_large)):
        x = rng.uniform(-1, 1, (batch, SIZES[0]))
        x_torch = torch.as_tensor(x, dtype=torch.float32)
        contenders = {"torch": lambda x=x_torch: model(x)}
        if analog is not None:
            contenders["aihwkit"] = lambda x=x_torch: analog(x)
        for dtype, net in nets.items():
            contenders[dtype] = lambda x=x, net=net: net.forward(x)
        contenders["output_noise"] = lambda x=x: output_net.forward(x)
        contenders |= exact_noise_floor(nets["float32"], batch)
        with torch.no_grad():
            t = timed(contenders, *repeats)
        t_torch, t_aihw = t["torch"], t.get("aihwkit")
        figures[f"b{batch}_torch_inferences_per_s"] = batch / t_torch
        figures[f"b{batch}_aihwkit_inferences_per_s"] = batch / t_aihw if t_aihw else None
        print(f"batch {batch}:")
        print(f"  torch float32      {batch / t_torch:12.4g} inferences/s  "
              f"({t_torch * 1e3:.3f} ms per call)")  # fmt: skip
        if t_aihw:
            print(f"  aihwkit            {batch / t_aihw:12.4g} inferences/s  "
                  f"({t_aihw * 1e3:.3f} ms per call)")  # fmt: skip
        else:
            print(f"  aihwkit            skipped: {aihwkit_status}")
        for dtype in nets:
            t_mem = t[dtype]
            key = f"b{batch}_{dtype}"
            figures[f"{key}_memcosim_inferences_per_s"] = batch / t_mem
            figures[f"{key}_ratio_vs_torch"] = t_mem / t_torch
            figures[f"{key}_ratio_vs_aihwkit"] = t_mem / t_aihw if t_aihw else None
            goal = f"  (goal ≤ {GOALS[key + '_ratio_vs_torch']}×)" if dtype == "float32" else ""
            print(f"  memcosim {dtype}   {batch / t_mem:12.4g} inferences/s  "
                  f"({t_mem * 1e3:.3f} ms per call)  → memcosim/torch = "
                  f"{t_mem / t_torch:.2f}×{goal}")  # fmt: skip
            if t_aihw:
                print(f"  {'':19s}→ memcosim/aihwkit = {t_mem / t_aihw:.2f}×")
        t_out = t["output_noise"]
        figures[f"b{batch}_output_noise_ratio_vs_torch"] = t_out / t_torch
        figures[f"b{batch}_output_noise_ratio_vs_aihwkit"] = t_out / t_aihw if t_aihw else None
        print(f"  memcosim output σ  {batch / t_out:12.4g} inferences/s  "
              f"({t_out * 1e3:.3f} ms per call)  → memcosim/torch = "
              f"{t_out / t_torch:.2f}×")  # fmt: skip
        t_floor = sum(t[part] for part in FLOOR_PARTS)
        per_output_floor = t["signal"] + t["normals"]
        figures[f"b{batch}_exact_noise_floor_s"] = t_floor
        figures[f"b{batch}_exact_noise_floor_ratio_vs_torch"] = t_floor / t_torch
        figures[f"b{batch}_per_output_noise_floor_ratio_vs_torch"] = per_output_floor / t_torch
        print("  floor of the exact read (float32, each part timed alone):")
        for part, what in FLOOR_PARTS.items():
            figures[f"b{batch}_floor_{part}_s"] = t[part]
            ratio = t[part] / t_torch
            print(f"    {part:9s} {t[part] * 1e3:7.3f} ms  → {ratio:.2f}× torch  ({what})")
        print(f"    sum       {t_floor * 1e3:7.3f} ms  → {t_floor / t_torch:.2f}× torch")
        print(f"    signal + normals, the least a read with independent noise per output "
              f"costs: {per_output_floor / t_torch:.2f}× torch")  # fmt: skip
    figures["aihwkit"] = aihwkit_status
    cosim_step(figures, repeats_small)
    kernel_crossover(figures, repeats_small)
    fused = {"fused_speedup_b1024": nets["float32"], "fused_speedup_b1024_output_noise": output_net}
    fused_passes(figures, fused, repeats_large)
    print("goals (issue #15), measured ratio against the goal:")
    for key, goal in GOALS.items():
        figures[f"goal_{key}"] = goal
        value = figures.get(key)
        verdict = "n/a" if value is None else ("met" if value <= goal else "not met")
        shown = "—" if value is None else f"{value:.2f}"
        print(f"  {key:36s} {shown:>6s} (≤ {goal})  {verdict}")

    net = nets["float64"]
    bill = net.forward(rng.uniform(-1, 1, (256, SIZES[0]))).ledger.per_inference()
    baseline = net.digital_baseline()
    wall_s = measure_wall_time(net.trained_model(), SIZES[0], repeats=20 if args.quick else 300)
    figures["energy_per_inference_j"] = bill["total"]["energy_j"]
    figures["latency_per_inference_s"] = bill["total"]["latency_s"]
    figures["digital_energy_per_inference_j_modelled"] = baseline.energy_j["total"]
    figures["digital_latency_per_inference_s_modelled"] = baseline.latency_s["total"]
    figures["torch_wall_time_s_measured"] = wall_s
    print("per inference (ledger, modelled):")
    for component, value in bill.items():
        energy_nj, latency_ns = value["energy_j"] * 1e9, value["latency_s"] * 1e9
        print(f"  {component:8s} {energy_nj:9.3f} nJ  {latency_ns:8.1f} ns")
    print(f"digital baseline ({baseline.platform.name}, weights in {baseline.weight_memory}): "
          f"{baseline.energy_j['total'] * 1e9:.1f} nJ and "
          f"{baseline.latency_s['total'] * 1e6:.2f} µs modelled; torch on this CPU "
          f"{wall_s * 1e6:.1f} µs (the simulator's cost, measured)")  # fmt: skip
    if args.json:
        write_benchmark_json(args.json, "bench_crossbar", figures)


if __name__ == "__main__":
    main()
