"""Bundled trained policies for the default scenarios, loaded with :mod:`importlib.resources`.

======== ================================ ============================================
name     trained on                       trained by (exact command also in the sidecar)
======== ================================ ============================================
static   ``nav/UAVGrid-v0``               ``python -m nav.train --env static --algo
                                          mdqn --episodes 300 --seed 1``
                                          (hardware-aware)
dynamic  ``nav/UAVGridDynamic-v0``        ``python -m nav.train --env dynamic
                                          --episodes 300 --seed 2 --lr 0.0005
                                          --hidden 64,64``
crossing ``nav/UAVGridCrossingRandom-v0`` ``python -m nav.train --env crossing-random
                                          --episodes 400 --seed 2 --lr 0.0005
                                          --hidden 64,64 --eval-episodes 10``
======== ================================ ============================================

The other settings are :class:`nav.training.spec.TrainSpec`'s defaults (Double DQN, ``geodesic``
reward, multi-modal sensing); the file is the run's ``best.pt``.

``crossing`` is trained on movers redrawn every episode (random crossings of the static
optimum, phases jittered by up to 3 steps) so that it reacts to movers rather than memorise
one schedule; the ``crossing`` scenario's fixed movers are one draw of that distribution.

Further training seeds of each (:data:`TRAINING_SEEDS`: ``static_s3``, ``static_s4``,
``dynamic_s3``, ``dynamic_s4``, ``crossing_s3``, ``crossing_s4``) were trained by the same
command with ``--seed 3`` and ``--seed 4``, whatever they learned, so that studies can show
the spread over training seeds (``reports.build`` flies each); their sidecars hold their
commands and figures.

``dynamic_fi`` is ``dynamic`` made tolerant of stuck-at faults by fault-injection
distillation (:mod:`nav.training.distill`) at the stuck-at rates measured on a 4 Mb HfO2
RRAM chip (9.04 % at Ron, 1.75 % at Roff; C.-Y. Chen et al., IEEE Trans. Computers 64(1),
2015), fault-aware pairs (:data:`FAULT_TOLERANT`; its sidecar holds the command and figures).

All see the env's default observation (``sensing="multi"``, patch half-size (4, 4, 1), 331
values) and act greedily with :meth:`~nav.agents.DQNAgent.act` (``epsilon=0``). Each file
pair ``NAME.pt`` + ``NAME.json`` is a regular :mod:`nav.agents.checkpoint` checkpoint, exported
from the run's ``best.pt`` by :func:`export_policy`, which keeps the weights, counters and
command and drops the optimizer moments and the replay buffer (so the files stay small; a
resumed run starts Adam afresh). The sidecar's ``extra.source`` records the run's summary
figures.

>>> agent = load_bundled_policy("static")
>>> agent.obs_dim, agent.n_actions
(331, 6)
"""

from __future__ import annotations

import contextlib
import importlib.resources
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from nav.agents import DQNAgent, read_sidecar

#: The bundled policy of each scenario (what ``[policy] name = "auto"`` flies).
POLICY_NAMES = ("static", "dynamic", "crossing")
#: Per training env (``nav.train --env``), its policy and the further training seeds trained
#: by the same command.
TRAINING_SEEDS = {
    "static": ("static", "static_s3", "static_s4"),
    "dynamic": ("dynamic", "dynamic_s3", "dynamic_s4"),
    "crossing-random": ("crossing", "crossing_s3", "crossing_s4"),
}
#: Fault-tolerant policies, each with its training env (``nav.train --env``): distilled by
#: ``nav.train --objective distill`` from that env's policy.
FAULT_TOLERANT = {"dynamic_fi": "dynamic"}
#: Every bundled policy name.
ALL_POLICIES = (
    *(name for names in TRAINING_SEEDS.values() for name in names),
    *FAULT_TOLERANT,
)


def policy_path(name: str) -> Any:
    """The traversable of the bundled ``NAME.pt`` (raises ValueError for an unknown name)."""
    if name not in ALL_POLICIES:
        raise ValueError(f"policy name must be one of {', '.join(ALL_POLICIES)}, got {name!r}")
    return importlib.resources.files(__name__) / f"{name}.pt"


@contextlib.contextmanager
def bundled_checkpoint(name: str) -> Iterator[Path]:
    """The file path of the bundled ``NAME.pt`` (its sidecar beside it) while the context
    lasts (raises ValueError for an unknown name)."""
    policy_path(name)
    with importlib.resources.as_file(importlib.resources.files(__name__)) as folder:
        yield Path(folder) / f"{name}.pt"


def load_bundled_policy(name: str) -> DQNAgent:
    """The bundled policy ``name`` (one of :data:`ALL_POLICIES`) as a :class:`DQNAgent`."""
    with bundled_checkpoint(name) as path:
        return DQNAgent.load(path, load_replay=False)


def bundled_sidecar(name: str) -> dict[str, Any]:
    """The sidecar of the bundled policy ``name`` (command, seed, config, summary figures)."""
    with bundled_checkpoint(name) as path:
        return read_sidecar(path)


def export_policy(
    checkpoint: str | os.PathLike[str], out: str | os.PathLike[str], **extra: Any
) -> Path:
    """Write the slim copy of ``checkpoint`` at ``out`` (``.pt`` + ``.json``).

    Weights (online and target), counters, seed, config and the training command are kept;
    the optimizer moments and replay buffer are dropped. ``extra`` is stored in the sidecar's
    ``extra.source`` next to the original sidecar's ``extra``.
    """
    src = read_sidecar(checkpoint)
    agent = DQNAgent.load(checkpoint, load_replay=False)
    slim = DQNAgent(agent.obs_dim, agent.n_actions, agent.config, seed=agent.seed)
    slim.online.load_state_dict(agent.online.state_dict())
    slim.target.load_state_dict(agent.target.state_dict())
    slim.env_steps, slim.updates, slim.episodes = agent.env_steps, agent.updates, agent.episodes
    source = {**(src.get("extra") or {}), **extra, "exported_from": str(checkpoint)}
    return slim.save(out, command=src.get("command"), extra={"source": source})
