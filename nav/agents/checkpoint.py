"""Checkpoint files of a DQN agent: weights, a JSON sidecar, optional replay.

This module knows files, not agents: :meth:`nav.agents.dqn.DQNAgent.save` hands it the
agent's state (:func:`write_checkpoint`) and :meth:`~nav.agents.dqn.DQNAgent.load` restores
the agent from what :func:`read_checkpoint` validated; it imports nothing of the agent.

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
import shlex
import sys
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from memcosim.outputs import atomic_write, write_json
from memcosim.provenance import package_versions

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
    return {"memcosim": "unknown", **package_versions(("memcosim", "torch", "numpy"))}


def default_command() -> str:
    """The command line of this process, shell-quoted."""
    argv = getattr(sys, "orig_argv", None) or [sys.executable, *sys.argv]
    return shlex.join(argv)


def write_checkpoint(
    path: str | os.PathLike[str],
    tensors: Mapping[str, Any],
    meta: Mapping[str, Any],
    *,
    command: str | None = None,
    replay: Callable[[Path], None] | None = None,
    replay_size: int = 0,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a checkpoint at ``path`` (``.pt`` + ``.json`` sidecar [+ ``.replay.npz``]).

    ``tensors`` go to the weights file (``torch.save``; it must hold the ``online`` network's
    state_dict, whose layer shapes the sidecar records); ``meta`` (JSON-able: ``algo``,
    ``obs_dim``, ``n_actions``, ``seed``, ``config``, ``counters``, ``epsilon``, ``rng``) opens
    the sidecar. ``replay``, when given, writes the replay buffer to the path it is handed
    (``replay_size`` transitions). ``command`` is recorded (default: this process's command
    line); ``extra`` is stored under ``"extra"``. Weights first, sidecar last, each atomically.
    Returns the sidecar's path.
    """
    weights, sidecar, replay_path = checkpoint_paths(path)
    weights.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": CHECKPOINT_FORMAT, **tensors}
    atomic_write(weights, lambda tmp: torch.save(payload, tmp))
    replay_info = None
    if replay is not None:
        atomic_write(replay_path, replay)
        replay_info = {"file": replay_path.name, "sha256": _sha256(replay_path),
                       "size": int(replay_size)}  # fmt: skip
    write_json(
        sidecar,
        {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            **meta,
            "weights": {
                "file": weights.name,
                "sha256": _sha256(weights),
                "layers": {k: list(v.shape) for k, v in tensors["online"].items()},
            },
            "replay": replay_info,
            "versions": versions(),
            "command": command if command is not None else default_command(),
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "extra": dict(extra or {}),
        },
    )
    if replay is None:
        replay_path.unlink(missing_ok=True)  # a buffer left by an earlier save is no longer valid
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


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint whose files :func:`read_checkpoint` checked, ready to restore from."""

    meta: dict[str, Any]
    """The validated sidecar."""
    tensors: dict[str, Any]
    """The weights file's content (state_dicts, generator states)."""
    replay: Path | None
    """The saved replay buffer, sha256 checked; None when none was saved or it is not wanted."""
    where: str
    """The weights file's path, for messages."""
    sidecar: str
    """The sidecar's path, for messages."""


def read_checkpoint(
    path: str | os.PathLike[str],
    *,
    load_replay: bool = True,
    obs_dim: int | None = None,
    n_actions: int | None = None,
) -> Checkpoint:
    """Read and check the checkpoint at ``path``: sidecar, sha256 of the weights (and of the
    replay buffer when ``load_replay``), the weights file's format, and — when given — that
    ``obs_dim`` / ``n_actions`` match (pass the environment's, so that resuming against an
    env of another size fails with a clear message). Raises :class:`CheckpointError`; warns
    :class:`CheckpointVersionWarning` for another memcosim or torch version."""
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
    if not weights.is_file():
        raise CheckpointError(f"checkpoint weights {where!r} not found (sidecar {sidecar.name})")
    if _sha256(weights) != meta["weights"].get("sha256"):
        raise CheckpointError(
            f"checkpoint weights {where!r} do not match their sidecar (sha256 differs): "
            "the file was modified, truncated or left from an interrupted save"
        )
    try:
        tensors = torch.load(weights, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt files
        raise CheckpointError(f"cannot read checkpoint weights {where!r}: {exc}") from None
    if not isinstance(tensors, dict) or tensors.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{where!r} is not a memcosim DQN checkpoint")
    info = meta.get("replay")
    saved_replay = None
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
        saved_replay = replay
    return Checkpoint(meta, tensors, saved_replay, where, str(sidecar))


def restore_module(module: torch.nn.Module, state: Any, name: str, where: str) -> None:
    """Load ``state`` into ``module`` after checking that its layers and shapes are the
    module's (raises :class:`CheckpointError` naming the layer)."""
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {where!r} lacks the {name} network's state_dict")
    expected = module.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint {where!r}: {name} network layers do not match the config "
            f"(missing {missing or 'none'}, unexpected {unexpected or 'none'})"
        )
    for layer, tensor in expected.items():
        got = tuple(state[layer].shape)
        if got != tuple(tensor.shape):
            raise CheckpointError(
                f"checkpoint {where!r}: {name} layer {layer} has shape {got}, but the config "
                f"builds {tuple(tensor.shape)}"
            )
    module.load_state_dict(state)


def restore_generators(
    generators: Mapping[str, torch.Generator], saved: Mapping[str, Any], where: str
) -> None:
    """Set each of ``generators`` to its saved state; one without a saved state (a checkpoint
    written before it was saved) keeps its seed, with a :class:`CheckpointWarning`."""
    for name, generator in generators.items():
        if name not in saved:
            warnings.warn(
                f"checkpoint {where!r} has no state of the {name} generator: it starts from "
                "its seed (training that resumes from here draws other noise than the run did)",
                CheckpointWarning,
                stacklevel=3,
            )
            continue
        try:
            generator.set_state(saved[name])
        except (TypeError, RuntimeError) as exc:
            raise CheckpointError(
                f"checkpoint {where!r}: unusable state of the {name} generator ({exc})"
            ) from None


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
                stacklevel=4,  # _check_versions <- read_checkpoint <- DQNAgent.load <- caller
            )
