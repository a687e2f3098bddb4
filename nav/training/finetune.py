"""Starting a run from a trained network (``nav.train --init``): fine-tuning.

Hardware-aware training is usually applied to a network already trained in floating point,
which is then fine-tuned with the device noise and faults injected (Joshi et al., "Accurate
deep neural network inference using computational phase-change memory", Nat. Commun. 11,
2473 (2020); IBM aihwkit's hardware-aware training). A spec with
:attr:`~nav.training.spec.TrainSpec.init` does that: :func:`start_from` sets the new agent's
online network to the checkpoint's online weights and its target network to a copy of them
(as a fresh run's target starts as a copy of its online network). Everything else is the
run's own: its algorithm, faults, learning rate, ε schedule from its start, episode count,
a fresh optimizer and an empty replay buffer, counters at 0.

Unlike ``--resume`` (:mod:`nav.training.resume`), which continues one run exactly, this starts
another run; the checkpoint must only fit the run's network: the same observation length,
number of actions and hidden widths, and the same layers (a multi-level fusion network's gate,
for example, exists only in such networks).

The weight-noise σ of :class:`nav.mdqn.HardwareAwareAgent` stays the one it measured on
construction, on the seed's initial network: the relative conductance error is the device
model's, not the weights' (:func:`nav.mdqn.measure_weight_sigma`), and keeping it so gives a
run resumed from a fine-tune's checkpoint the σ of the uninterrupted run.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

from nav.agents import CheckpointError, DQNAgent


@contextlib.contextmanager
def init_checkpoint(source: str) -> Iterator[Path]:
    """The checkpoint file that ``--init SOURCE`` names, while the context lasts: a bundled
    policy (a name of :data:`nav.policies.ALL_POLICIES`, which wins over a file of that name)
    or a checkpoint path (``.pt`` or its ``.json`` sidecar). Raises ValueError naming
    ``--init`` when it is neither."""
    from nav.policies import ALL_POLICIES, bundled_checkpoint

    if source in ALL_POLICIES:
        with bundled_checkpoint(source) as path:
            yield path
        return
    path = Path(source)
    if not path.is_file():
        raise ValueError(
            f"--init: {source!r} is neither a bundled policy ({', '.join(ALL_POLICIES)}) "
            "nor a checkpoint file"
        )
    yield path


def start_from(agent: DQNAgent, source: str) -> None:
    """Set ``agent``'s online network to the online weights of checkpoint ``source``
    (:func:`init_checkpoint`) and its target network to a copy of them; nothing else of the
    agent changes.

    Raises ValueError, one line naming ``--init``, when the checkpoint cannot be read or its
    obs_dim, n_actions, hidden widths or layers differ from ``agent``'s.
    """
    from nav.agents.checkpoint import read_checkpoint, restore_module

    try:
        with init_checkpoint(source) as path:
            ck = read_checkpoint(path, load_replay=False)
        meta = ck.meta
        theirs = (meta["obs_dim"], meta["n_actions"], tuple(meta["config"].get("hidden", ())))
        mine = (agent.obs_dim, agent.n_actions, agent.config.hidden)
        for what, t, m in zip(("obs_dim", "n_actions", "hidden widths"), theirs, mine, strict=True):
            if t != m:
                raise ValueError(
                    f"--init: checkpoint {source!r} has {what} {_show(t)}, the run has {_show(m)}"
                )
        restore_module(agent.online, ck.tensors.get("online"), "online", ck.where)
    except CheckpointError as exc:
        raise ValueError(f"--init: {exc}") from None
    agent.sync_target()


def _show(value: object) -> str:
    """``64,64`` for widths (as ``--hidden`` takes them), else the value."""
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return str(value)
