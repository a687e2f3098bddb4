"""The policy a scenario flies: a bundled trained checkpoint or a checkpoint file.

``[policy] name = "auto"`` picks the bundled policy trained for the scenario's world
(``static`` without moving obstacles, ``dynamic`` with Table 7's, ``crossing`` with
crossing movers); another name picks that
bundled policy; ``checkpoint = "PATH"`` loads a checkpoint written by ``python -m nav.train``
(``PATH`` with its ``.json`` sidecar). There is no fallback: a missing policy is an error
that says how to make one, never an untrained network.
"""

from __future__ import annotations

from typing import Any

from cosim.scenario import Scenario


class PolicyUnavailable(ValueError):
    """The scenario's policy cannot be loaded: a configuration error (exit status 2)."""


def policy_name(scenario: Scenario) -> str:
    """The bundled policy name a scenario asks for ('' when it names a checkpoint)."""
    if scenario.policy.checkpoint:
        return ""
    if scenario.policy.name == "auto":
        return {"table7": "dynamic", "crossing": "crossing"}.get(scenario.world.dynamic, "static")
    return scenario.policy.name


#: The reward a policy is scored with when its sidecar records none: the paper's design.
DEFAULT_REWARD = "improved_apf"


def policy_training_spec(scenario: Scenario) -> dict[str, Any]:
    """The training options of the scenario's policy, from its sidecar ({} if none recorded).

    A training run (:func:`nav.training.resume.sidecar_extra`) records its options in the
    checkpoint's sidecar as ``extra.train_spec``; a bundled policy exported from one keeps
    them as ``extra.source.train_spec``.
    """
    from nav.agents.checkpoint import read_sidecar

    if scenario.policy.checkpoint:
        sidecar = read_sidecar(scenario.policy.checkpoint)
    else:
        from nav.policies import bundled_sidecar

        sidecar = bundled_sidecar(policy_name(scenario))
    extra = sidecar.get("extra") or {}
    return dict(extra.get("train_spec") or (extra.get("source") or {}).get("train_spec") or {})


def policy_reward(scenario: Scenario) -> str:
    """The reward design the scenario's policy was trained with (:data:`DEFAULT_REWARD` when
    its sidecar records none)."""
    return str(policy_training_spec(scenario).get("reward") or DEFAULT_REWARD)


def policy_sensor_preset(scenario: Scenario) -> str:
    """The sensor preset the scenario's policy was trained with (``TrainSpec.to_json`` leaves
    the default out of the sidecar)."""
    from nav.sensors import DEFAULT_SENSOR_PRESET

    return str(policy_training_spec(scenario).get("sensor_preset") or DEFAULT_SENSOR_PRESET)


def policy_gnss(scenario: Scenario) -> str | None:
    """The GNSS receiver the scenario's policy was trained with (:data:`nav.sensors.GNSS_RECEIVERS`;
    the sidecar leaves the default out), or None if it was trained on the ``table1`` preset,
    which has no receiver model."""
    from nav.sensors import DEFAULT_GNSS

    if policy_sensor_preset(scenario) != "realistic":
        return None
    return str(policy_training_spec(scenario).get("gnss") or DEFAULT_GNSS)


def policy_fault_injection(scenario: Scenario) -> dict[str, float]:
    """The stuck-at rates [-] the scenario's policy was trained with by fault-injection
    training (``nav.train --algo mdqn --stuck-on-rate R --stuck-off-rate R``: the sidecar's
    ``train_spec.mdqn.hardware``), as summary.json records them: ``policy_stuck_on_rate``
    (devices stuck at Ron) and ``policy_stuck_off_rate`` (at Roff); 0 for a policy trained
    without faults."""
    hardware = (policy_training_spec(scenario).get("mdqn") or {}).get("hardware") or {}
    return {
        "policy_stuck_on_rate": float(hardware.get("stuck_on_rate", 0.0)),
        "policy_stuck_off_rate": float(hardware.get("stuck_off_rate", 0.0)),
    }


def load_policy(scenario: Scenario) -> Any:
    """The :class:`nav.agents.DQNAgent` the scenario flies (greedy; no exploration)."""
    from nav.agents import DQNAgent
    from nav.agents.checkpoint import CheckpointError

    if scenario.policy.checkpoint:
        try:
            return DQNAgent.load(scenario.policy.checkpoint, load_replay=False)
        except (CheckpointError, OSError) as exc:
            raise PolicyUnavailable(f"policy.checkpoint: {exc}") from None
    name = policy_name(scenario)
    try:
        from nav.policies import load_bundled_policy
    except ImportError:
        raise PolicyUnavailable(
            f"no bundled policy {name!r} in this installation: train one with "
            f"`python -m nav.train` and set [policy] checkpoint = PATH"
        ) from None
    try:
        return load_bundled_policy(name)
    except (KeyError, ValueError, OSError) as exc:
        raise PolicyUnavailable(f"policy.name: {exc}") from None
