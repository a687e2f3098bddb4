"""Benchmark: write-verify programming of 128×128 differential pairs (32,768 devices).

Measures, in one run on this machine:

* the vectorised direct integrator (one ``solve_ivp`` call per pulse round for every device
  still being programmed) against a loop of per-device ``solve_ivp`` calls — the loop is
  timed on a sample of devices and extrapolated by device·pulses;
* fast mode (tabulated flow, :mod:`accel.flowmap`) against the vectorised direct mode.

Targets: >= 100× over the per-device loop; the whole array in < 10 s.

    python benchmarks/bench_device.py [--quick] [--json PATH]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from accel.device import DeviceArray, DeviceParams, Variation
from accel.programming import WriteVerifyConfig, write_verify
from memcosim.outputs import write_benchmark_json
from memcosim.provenance import cpu_model


def timed(fn):
    start = time.perf_counter()
    result = fn()
    return result, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="16×16 pairs, 8-device loop sample")
    parser.add_argument("--json", help="write the figures as a benchmark record (JSON)")
    args = parser.parse_args()

    side, sample = (16, 8) if args.quick else (128, 24)
    n = 2 * side * side  # a differential pair is two devices
    rng = np.random.default_rng(2026)
    params = DeviceParams()
    spread = Variation(r_on_d2d=0.05, r_off_d2d=0.05, x0_d2d=0.05, v_th_d2d=0.05, mu_v_d2d=0.05)
    devices = DeviceArray.sample(params, n, spread, rng)
    targets = params.g_min_s + rng.uniform(0.02, 0.7, n) * (params.g_max_s - params.g_min_s)

    fast, t_fast = timed(lambda: write_verify(devices, targets, WriteVerifyConfig(method="fast")))
    direct_config = WriteVerifyConfig(method="direct")
    direct, t_direct = timed(lambda: write_verify(devices, targets, direct_config))

    index = rng.choice(n, sample, replace=False)
    loop_pulses = 0
    start = time.perf_counter()
    for k in index:
        one = write_verify(devices.take([k]), targets[[k]], direct_config)
        loop_pulses += int(one.pulses[0])
    t_loop_sample = time.perf_counter() - start
    device_pulses = int(direct.pulses.sum())
    t_loop = t_loop_sample / loop_pulses * device_pulses

    figures = {
        "devices": n,
        "device_pulses": device_pulses,
        "converged_fraction_fast": float(fast.converged.mean()),
        "converged_fraction_direct": float(direct.converged.mean()),
        "time_fast_s": t_fast,
        "time_direct_vectorised_s": t_direct,
        "time_per_device_loop_extrapolated_s": t_loop,
        "loop_sample_devices": sample,
        "device_pulses_per_s_fast": fast.pulses.sum() / t_fast,
        "device_pulses_per_s_direct": device_pulses / t_direct,
        "device_pulses_per_s_loop": loop_pulses / t_loop_sample,
        "ratio_vectorised_vs_loop": t_loop / t_direct,
        "ratio_fast_vs_direct": t_direct / t_fast,
        "target_ratio_vs_loop": 100.0,
        "target_array_time_s": 10.0,
        "cpu_model": cpu_model(),
    }
    print(f"CPU: {figures['cpu_model']} (absolute figures are this CPU's; ratios travel)")
    print(f"write-verify of {n} devices ({side}×{side} differential pairs), Table 5 + 5 % d2d")
    print(
        f"  fast mode          {t_fast:8.2f} s  {figures['device_pulses_per_s_fast']:12.3g} "
        "device·pulses/s"
    )
    print(
        f"  direct, vectorised {t_direct:8.2f} s  {figures['device_pulses_per_s_direct']:12.3g} "
        "device·pulses/s"
    )
    print(
        f"  direct, per-device loop (extrapolated from {sample} devices) {t_loop:8.1f} s  "
        f"{figures['device_pulses_per_s_loop']:12.3g} device·pulses/s"
    )
    print(f"  ratio vectorised / loop: {figures['ratio_vectorised_vs_loop']:.0f}×  (target ≥ 100×)")
    print(f"  ratio fast / direct:     {figures['ratio_fast_vs_direct']:.1f}×")
    print(f"  whole array, fast mode:  {t_fast:.2f} s  (target < 10 s)")
    if args.json:
        write_benchmark_json(args.json, "bench_device", figures)


if __name__ == "__main__":
    main()
