"""Bit-identity of the environment's outputs across speed work: digests of observations,
rewards, episode ends, info values and the generators' final states for both sensor presets x
the three sensing modes x both bundled maps (and two runs with ``modality_states``), against
digests recorded from the whole-array numpy code, before the compiled loops of
:mod:`nav.kernels` replaced its passes.

A digest that changes means a trained policy or a result folder would no longer reproduce:
the change is a behaviour change, not a speed-up, and needs its own decision (and new digests).
"""

from __future__ import annotations

import hashlib

import gymnasium as gym
import numpy as np
import pytest

import nav  # noqa: F401  (registers the ids)
from nav.env import grid_env

STEPS = 300
SEED = 7

#: sha256 digests recorded from main at 0c0b155 (before nav.kernels), per
#: (sensor_preset, sensing, height_map, modality_states).
RECORDED: dict[tuple[str, str, str, bool], str] = {
    (
        "table1",
        "single",
        "default",
        False,
    ): "5bb1391695fdd929549d7bb7b25d9ee210ea68f7fed9455fa160fd061fe93921",
    (
        "table1",
        "single",
        "walls",
        False,
    ): "0ce413f3c9e6ccc657494d4d5323940aac480bc4841cd5a9428012a247580c8f",
    (
        "table1",
        "dual",
        "default",
        False,
    ): "6eefe77f4796bb72e5f8c74b7774875b3af41499d916a8e8505b18ae35f7ad7d",
    (
        "table1",
        "dual",
        "walls",
        False,
    ): "fb97c9dfe2c0390d2f74e4f79f3b7de7835139fc9c5f7c553aac17967b1bddc0",
    (
        "table1",
        "multi",
        "default",
        False,
    ): "5319820dfe088141d7bd1c912d3b7efab4d111225fc78f6f2c521491e7fef69d",
    (
        "table1",
        "multi",
        "walls",
        False,
    ): "ec86c5fcfc743dcc547a8e84d3493c7ae683713229be18776ed04bb4f82c3269",
    (
        "realistic",
        "single",
        "default",
        False,
    ): "7969e940b018e74025e8b073df1f972e9b508b7437b45f9c70f13212567bd83b",
    (
        "realistic",
        "single",
        "walls",
        False,
    ): "90b3ff17a35fba9b10ef20fececc92eb2c101fe7bb8f1af7760d6915278013be",
    (
        "realistic",
        "dual",
        "default",
        False,
    ): "080851c321b29049a2fd54d87f83e3c71ab160ace6174a7854a0a5aeae18caa0",
    (
        "realistic",
        "dual",
        "walls",
        False,
    ): "7f00f8d463587c41e7eb2b0952f5dcb1110725bde2919f3d479dd2fd4c9574e8",
    (
        "realistic",
        "multi",
        "default",
        False,
    ): "da8fd90d841c2530dafd1fe67ed4604287fde7b49334f633189c794df5bec312",
    (
        "realistic",
        "multi",
        "walls",
        False,
    ): "bf0f0ec789e817694cc76b93e9cde0a732a4a87fed323e6ab15ce56936b39f8b",
    (
        "table1",
        "multi",
        "default",
        True,
    ): "501ffed4487221b7dd380e6aa99f167366907b85bdaada4f16c39c5ba11d39fa",
    (
        "table1",
        "dual",
        "walls",
        True,
    ): "1d4b622a1d5b69e03c4cb9cf69ad3a05cd6956b946e9f7b05323f7626555894e",
}


def run_digest(
    preset: str, sensing: str, height_map: str, modality_states: bool, steps: int = STEPS
) -> str:
    """sha256 of ``steps`` uniformly random steps of ``nav/UAVGridDynamic-v0`` (resets on
    episode ends, the reset outputs included) and of the generators' states at the end."""
    env = gym.make(
        "nav/UAVGridDynamic-v0",
        sensing=sensing,
        sensor_preset=preset,
        height_map=height_map,
        modality_states=modality_states,
    )
    h = hashlib.sha256()

    def take_info(info: dict) -> None:
        h.update(repr((info["t"], info["pose"], info["events"], info["collision"])).encode())
        h.update(repr(sorted(info["fusion_weights"].items())).encode())
        h.update(np.asarray(info["pose_estimate_m"], dtype=np.float64).tobytes())
        h.update(np.asarray(info["decision_weights"], dtype=np.float64).tobytes())
        h.update(info["dynamic_obstacles"].tobytes())
        h.update(repr(bool(info["vision_occluded"])).encode())
        if modality_states:
            h.update(info["modality_states"].tobytes())

    obs, info = env.reset(seed=SEED)
    h.update(obs.tobytes())
    take_info(info)
    actions = np.random.default_rng(SEED).integers(0, env.action_space.n, size=steps)
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(int(a))
        h.update(obs.tobytes())
        h.update(np.float64(reward).tobytes())
        h.update(repr((terminated, truncated)).encode())
        take_info(info)
        if terminated or truncated:
            obs, info = env.reset()
            h.update(obs.tobytes())
            take_info(info)
    base = grid_env(env)
    h.update(repr(base.np_random.bit_generator.state).encode())
    for name, rng in sorted(getattr(base, "_sensor_rngs", {}).items()):
        h.update(name.encode() + repr(rng.bit_generator.state).encode())
    env.close()
    return h.hexdigest()


def platform_digest() -> str:
    """sha256 of numpy's ``exp`` and BLAS dot products on fixed inputs: the two operations of
    a step whose last bit depends on the build and CPU (SIMD ``exp`` kernels, BLAS blocking)."""
    x = np.linspace(-12.0, 12.0, 2049)
    h = hashlib.sha256(np.exp(x).tobytes())
    for n in (81, 242, 243, 600):
        v = np.sin(np.arange(n) * 0.37) ** 2
        h.update(np.float64(v @ (np.arange(n) % 2.0)).tobytes())
    return h.hexdigest()


#: :func:`platform_digest` where :data:`RECORDED` was recorded (AMD EPYC, x86-64 AVX2).
RECORDED_PLATFORM = "834ab4277d49cd5dee38ec38bf5b8cb816ebecadbf8e0465f21229ca840dd08b"

CASES = [
    (preset, sensing, height_map, False)
    for preset in ("table1", "realistic")
    for sensing in ("single", "dual", "multi")
    for height_map in ("default", "walls")
] + [("table1", "multi", "default", True), ("table1", "dual", "walls", True)]


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(str(v) for v in c))
def test_outputs_bit_identical_to_recorded(case):
    if platform_digest() != RECORDED_PLATFORM:
        pytest.skip("numpy's exp or BLAS rounds differently here than where the digests were made")
    assert run_digest(*case) == RECORDED[case]


if __name__ == "__main__":  # prints RECORDED_PLATFORM and RECORDED of the code checked out
    print(f"RECORDED_PLATFORM = {platform_digest()!r}")
    for case in CASES:
        print(f"    {case!r}: {run_digest(*case)!r},")
