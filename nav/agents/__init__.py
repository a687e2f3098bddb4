"""Value-based agents for the navigation task: DQN and Double DQN.

- :mod:`nav.agents.dqn` — :class:`DQNAgent` and :class:`DQNConfig` (Table 2 defaults), the
  Q-network builder (a plain ``nn.Sequential`` of ``Linear``/``ReLU``), TD targets with
  terminated/truncated handling and action masks, the replaceable act-time Q-function hook;
- :mod:`nav.agents.replay` — the uniform replay buffer;
- :mod:`nav.agents.schedules` — the ε-greedy schedule;
- :mod:`nav.agents.checkpoint` — the checkpoint files (weights + JSON sidecar + optional
  replay) and their validation; :meth:`DQNAgent.save` / :meth:`DQNAgent.load` use it;
- :mod:`nav.agents.loop` — episode, evaluation and training loops over a gymnasium-style env.

Typical use::

    agent = DQNAgent.for_env(env, DQNConfig(double=True), seed=0)
    train(env, agent, episodes=300, seed=0)
    agent.save("runs/x/last.pt", save_replay=True)
    agent = DQNAgent.load("runs/x/last.pt", obs_dim=agent.obs_dim, n_actions=agent.n_actions)

Neither importing this package nor constructing an agent changes thread counts (a
process-wide setting); the command-line tools hold torch and BLAS to one thread while they
run (:func:`memcosim.cli.run_cli`), the faster choice for these small networks.
"""

from nav.agents.checkpoint import (
    CheckpointError,
    CheckpointVersionWarning,
    CheckpointWarning,
    read_sidecar,
)
from nav.agents.dqn import DQNAgent, DQNConfig, build_q_network, env_dims
from nav.agents.loop import EpisodeStats, evaluate, run_episode, train
from nav.agents.replay import Batch, ReplayBuffer
from nav.agents.schedules import EpsilonSchedule

__all__ = [
    "Batch",
    "CheckpointError",
    "CheckpointVersionWarning",
    "CheckpointWarning",
    "DQNAgent",
    "DQNConfig",
    "EpisodeStats",
    "EpsilonSchedule",
    "ReplayBuffer",
    "build_q_network",
    "env_dims",
    "evaluate",
    "read_sidecar",
    "run_episode",
    "train",
]
