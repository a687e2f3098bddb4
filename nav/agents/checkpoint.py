"""Checkpoints of a :class:`~nav.agents.dqn.DQNAgent`: weights, a JSON sidecar, optional replay.

A checkpoint at ``DIR/NAME.pt`` is up to three files:

- ``NAME.pt`` — ``torch.save`` of the online and target state_dicts, the optimizer state and
  the states of the agent's own torch generators (:meth:`DQNAgent.torch_generators`);
- ``NAME.json`` — the sidecar: format and version, ``algo``, ``obs_dim``, ``n_actions``,
  ``seed``, the full config (ε schedule included), the counters (``env_steps``, ``updates``,
  ``episodes``), the current ε, the generator states for ε-greedy and replay sampling, layer
  shapes and sha256 of the other files, library versions, the command that made it, the time;
- ``NAME.replay.npz`` — the replay buffer, only when saved with ``save_replay=True``.

Loading rebuilds the agent from the sidecar and restores everything, so training resumes
where it stopped: ε continues along its schedule from the restored counter, the target network
and Adam moments are the saved ones, and — when the replay buffer was saved — the same
minibatches are drawn as in an uninterrupted run. Without a saved buffer learning pauses until
the buffer has refilled to ``learning_starts`` transitions.

The files are written weights first and sidecar last, each atomically (temporary file, then
rename); the sidecar's sha256 of the weights file catches a weights file left from an
interrupted overwrite. Any problem on loading — missing or unparsable sidecar, unknown format
version, sha256 mismatch, unreadable weights, layer shapes that do not match the config, an
environment of another size — raises :class:`CheckpointError` (a ``ValueError``, so the CLIs
turn it into one line and exit status 2) naming the file and what is wrong. A checkpoint
written by another memcosim or torch version loads with a :class:`CheckpointVersionWarning`.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import platform
import shlex
import sys
import warnings
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from accel.outputs import atomic_write, write_json
from nav.agents.dqn import DQNConfig

if TYPE_CHECKING:
    from nav.agents.dqn import DQNAgent

#: ``format`` field of the sidecar.
CHECKPOINT_FORMAT = "memcosim.dqn-checkpoint"
#: Sidecar layout version this code writes and reads.
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded (corrupt, mismatched or from an unknown format)."""


class CheckpointWarning(UserWarning):
    """Something about a checkpoint worth knowing that does not stop it loading."""


class CheckpointVersionWarning(CheckpointWarning):
    """The checkpoint was written by a different memcosim or torch version."""


def checkpoint_paths(path: str | os.PathLike[str]) -> tuple[Path, Path, Path]:
    """``(weights .pt, sidecar .json, replay .replay.npz)`` for a checkpoint path.

    ``path`` may name the weights file or the sidecar; a path with another or no suffix
    gets ``.pt`` / ``.json`` / ``.replay.npz`` appended to its stem.

    >>> [p.name for p in checkpoint_paths("runs/a/best.pt")]
    ['best.pt', 'best.json', 'best.replay.npz']
    """
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".pt", ".json") else p
    return (
        stem.with_name(stem.name + ".pt"),
        stem.with_name(stem.name + ".json"),
        stem.with_name(stem.name + ".replay.npz"),
    )


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def versions() -> dict[str, str]:
    """The library versions recorded in a sidecar."""
    try:
        ours = metadata.version("memcosim")
    except metadata.PackageNotFoundError:
        ours = "unknown"
    return {
        "memcosim": ours,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def default_command() -> str:
    """The command line of this process, shell-quoted."""
    argv = getattr(sys, "orig_argv", None) or [sys.executable, *sys.argv]
    return shlex.join(argv)


def save_checkpoint(
    agent: DQNAgent,
    path: str | os.PathLike[str],
    *,
    command: str | None = None,
    save_replay: bool = False,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``agent`` to ``path`` (``.pt`` + ``.json`` sidecar [+ ``.replay.npz``]).

    ``command`` is recorded in the sidecar (default: this process's command line); ``extra``
    is stored under ``"extra"`` (JSON-able values, e.g. the env and reward settings).
    Returns the sidecar's path.
    """
    weights, sidecar, replay = checkpoint_paths(path)
    weights.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "online": agent.online.state_dict(),
        "target": agent.target.state_dict(),
        "optimizer": agent.optimizer.state_dict(),
        "generators": {name: g.get_state() for name, g in agent.torch_generators().items()},
    }
    atomic_write(weights, lambda tmp: torch.save(payload, tmp))
    replay_info = None
    if save_replay:
        atomic_write(replay, agent.replay.save)
        replay_info = {"file": replay.name, "sha256": _sha256(replay), "size": len(agent.replay)}
    meta = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "algo": agent.config.algo,
        "obs_dim": agent.obs_dim,
        "n_actions": agent.n_actions,
        "seed": agent.seed,
        "config": agent.config.to_dict(),
        "counters": {
            "env_steps": agent.env_steps,
            "updates": agent.updates,
            "episodes": agent.episodes,
        },
        "epsilon": agent.epsilon,
        "rng": {
            "act": agent.act_rng.bit_generator.state,
            "replay": agent.replay.rng.bit_generator.state,
        },
        "weights": {
            "file": weights.name,
            "sha256": _sha256(weights),
            "layers": {k: list(v.shape) for k, v in agent.online.state_dict().items()},
        },
        "replay": replay_info,
        "versions": versions(),
        "command": command if command is not None else default_command(),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "extra": extra or {},
    }
    write_json(sidecar, meta)
    if not save_replay:
        replay.unlink(missing_ok=True)  # a buffer left by an earlier save is no longer valid
    return sidecar


def read_sidecar(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The validated sidecar of the checkpoint at ``path`` (raises :class:`CheckpointError`)."""
    _, sidecar, _ = checkpoint_paths(path)
    if not sidecar.is_file():
        raise CheckpointError(f"checkpoint sidecar {str(sidecar)!r} not found")
    try:
        meta = json.loads(sidecar.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(
            f"checkpoint sidecar {str(sidecar)!r} is not valid JSON: {exc}"
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise CheckpointError(
            f"{str(sidecar)!r} is not a memcosim DQN checkpoint sidecar "
            f"(format {got!r}, expected {CHECKPOINT_FORMAT!r})"
        )
    version = meta.get("format_version")
    if version != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"checkpoint {str(sidecar)!r} has format version {version!r}; this memcosim reads "
            f"version {CHECKPOINT_VERSION}"
        )
    required = ("obs_dim", "n_actions", "seed", "config", "counters", "rng", "weights", "versions")
    missing = [k for k in required if k not in meta]
    if missing:
        raise CheckpointError(f"checkpoint sidecar {str(sidecar)!r} lacks {', '.join(missing)}")
    return meta


def load_checkpoint(
    path: str | os.PathLike[str],
    *,
    load_replay: bool = True,
    obs_dim: int | None = None,
    n_actions: int | None = None,
    agent_cls: Callable[..., DQNAgent] | None = None,
) -> DQNAgent:
    """Rebuild the agent saved at ``path``, ready to act or to resume training.

    ``obs_dim`` / ``n_actions``, when given, must match the checkpoint (pass the environment's,
    so that resuming against an env of another size fails with a clear message).
    ``load_replay=False`` skips a saved replay buffer. ``agent_cls`` builds the agent, called
    as ``(obs_dim, n_actions, config, seed=...)`` (default :class:`DQNAgent`). Raises
    :class:`CheckpointError`.
    """
    from nav.agents.dqn import DQNAgent

    cls = agent_cls or DQNAgent
    weights, sidecar, replay = checkpoint_paths(path)
    meta = read_sidecar(path)
    where = str(weights)
    for name, want in (("obs_dim", obs_dim), ("n_actions", n_actions)):
        if want is not None and meta[name] != want:
            raise CheckpointError(
                f"checkpoint {where!r} was trained with {name} = {meta[name]}, but the "
                f"environment has {name} = {want}"
            )
    _check_versions(meta["versions"], where)
    try:
        config = DQNConfig.from_dict(meta["config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(sidecar)!r} has an invalid config: {exc}") from None
    if not weights.is_file():
        raise CheckpointError(f"checkpoint weights {where!r} not found (sidecar {sidecar.name})")
    if _sha256(weights) != meta["weights"].get("sha256"):
        raise CheckpointError(
            f"checkpoint weights {where!r} do not match their sidecar (sha256 differs): "
            "the file was modified, truncated or left from an interrupted save"
        )
    try:
        payload = torch.load(weights, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt files
        raise CheckpointError(f"cannot read checkpoint weights {where!r}: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{where!r} is not a memcosim DQN checkpoint")
    try:
        agent = cls(int(meta["obs_dim"]), int(meta["n_actions"]), config, seed=int(meta["seed"]))
    except ValueError as exc:
        raise CheckpointError(f"checkpoint {str(sidecar)!r}: {exc}") from None
    for key in ("online", "target"):
        _load_state(agent, key, payload.get(key), where)
    try:
        agent.optimizer.load_state_dict(payload["optimizer"])
    except (KeyError, ValueError, RuntimeError) as exc:
        raise CheckpointError(
            f"checkpoint {where!r}: optimizer state does not fit: {exc}"
        ) from None
    saved_generators = payload.get("generators", {})
    for name, generator in agent.torch_generators().items():
        if name not in saved_generators:  # written before generator states were saved
            warnings.warn(
                f"checkpoint {where!r} has no state of the {name} generator: it starts from "
                "its seed (training that resumes from here draws other noise than the run did)",
                CheckpointWarning,
                stacklevel=2,
            )
            continue
        try:
            generator.set_state(saved_generators[name])
        except (TypeError, RuntimeError) as exc:
            raise CheckpointError(
                f"checkpoint {where!r}: unusable state of the {name} generator ({exc})"
            ) from None
    counters = meta["counters"]
    try:
        agent.env_steps = int(counters["env_steps"])
        agent.updates = int(counters["updates"])
        agent.episodes = int(counters["episodes"])
        agent.act_rng.bit_generator.state = meta["rng"]["act"]
        agent.replay.rng.bit_generator.state = meta["rng"]["replay"]
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(
            f"checkpoint {str(sidecar)!r}: bad counters or rng state: {exc}"
        ) from None
    info = meta.get("replay")
    if load_replay and info:
        if not replay.is_file():
            raise CheckpointError(
                f"checkpoint {where!r} names a saved replay buffer {replay.name!r} that is "
                "missing (load with load_replay=False to resume without it)"
            )
        if _sha256(replay) != info.get("sha256"):
            raise CheckpointError(
                f"replay buffer {str(replay)!r} does not match its sidecar (sha256 differs)"
            )
        try:
            agent.replay.load(replay)
        except ValueError as exc:
            raise CheckpointError(str(exc)) from None
    return agent


def _load_state(agent: DQNAgent, key: str, state: Any, where: str) -> None:
    net = getattr(agent, key)
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {where!r} lacks the {key} network's state_dict")
    expected = net.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint {where!r}: {key} network layers do not match the config "
            f"(missing {missing or 'none'}, unexpected {unexpected or 'none'})"
        )
    for name, tensor in expected.items():
        got = tuple(state[name].shape)
        if got != tuple(tensor.shape):
            raise CheckpointError(
                f"checkpoint {where!r}: {key} layer {name} has shape {got}, but the config "
                f"builds {tuple(tensor.shape)}"
            )
    net.load_state_dict(state)


def _check_versions(saved: Any, where: str) -> None:
    if not isinstance(saved, dict):
        raise CheckpointError(f"checkpoint {where!r}: 'versions' is not a mapping")
    now = versions()
    for lib in ("memcosim", "torch"):
        if saved.get(lib) != now[lib]:
            warnings.warn(
                f"checkpoint {where!r} was written with {lib} {saved.get(lib)}, "
                f"this is {lib} {now[lib]}",
                CheckpointVersionWarning,
                stacklevel=3,
            )
