"""DQN and Double DQN (the paper's "Path Planning Decision Based on DQN" and DDQN-3D).

One :class:`DQNAgent` does both; ``DQNConfig.double`` picks the target:

- DQN: y = r + γ·(1 − terminated)·max_a′ Q(s′, a′; θ⁻)
- Double DQN: y = r + γ·(1 − terminated)·Q(s′, argmax_a′ Q(s′, a′; θ); θ⁻)
  (the online network chooses a′, the target network values it; van Hasselt et al. 2016).

Terminated transitions do not bootstrap; truncated ones (time limits) do. When the
environment gives an action mask (``info["action_mask"]``, True = allowed), ε-greedy draws and
the greedy argmax are restricted to the allowed actions, and so is the max (or argmax) over a′
in the target, using the mask stored with s′ in the replay buffer.

The Q-network is a plain ``torch.nn.Sequential`` of ``Linear`` and ``ReLU`` layers
(:func:`build_q_network`) — exactly what the accelerator maps onto memristive tiles. Acting
goes through :attr:`DQNAgent.q_function`, a replaceable hook: by default the online network's
forward pass (in numpy, on views of its parameters: :meth:`DQNAgent.network_q`); set it to a
memristive forward pass, or to a decision-level fusion of per-modality Q values, and
:meth:`DQNAgent.act` uses that instead. Training goes through :meth:`DQNAgent.train_q` (the
online network; subclasses may override it, e.g. to inject device noise) and
:meth:`DQNAgent.apply_gradients`; when neither is overridden and the optimizer is plain Adam,
the same update runs in numpy (:mod:`nav.agents.numpy_mlp`, checked against autograd and
``torch.optim.Adam`` in the tests), less than half torch's time at these sizes.

Table 2 defaults (``DQNConfig()``): γ = 0.99, lr = 0.01, replay 50,000, target network copied
every 400 **environment steps** (``target_update_unit="updates"`` counts gradient updates
instead; with ``train_every=1`` the two differ only by the ``learning_starts`` warm-up), ε from
1.0 to 0.05 linearly over the first 10,000 environment steps, then held. Values the paper's
Table 2 does not give are ours: Adam, batch 64, learning starts after 1,000 transitions, one
gradient update per environment step, MSE loss (the paper's squared TD error; ``loss="huber"``
for the Huber/smooth-L1 loss), gradient-norm clipping at 10, two hidden layers of 64.

>>> agent = DQNAgent(obs_dim=3, n_actions=4, seed=0)
>>> agent.act([0.0, 0.5, 1.0], epsilon=0.0) in range(4)
True
>>> [type(m).__name__ for m in agent.online]
['Linear', 'ReLU', 'Linear', 'ReLU', 'Linear']
"""

from __future__ import annotations

import copy
import dataclasses
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from nav.agents.numpy_mlp import FlatAdam, Layer, LayerViews, backward, forward
from nav.agents.replay import Batch, ReplayBuffer, _as_mask
from nav.agents.schedules import EpsilonSchedule

LossName = Literal["mse", "huber"]
OptimizerName = Literal["adam", "rmsprop", "sgd"]
TargetUnit = Literal["env_steps", "updates"]

#: A replacement act-time Q-function: observation(s) in, Q values (last axis n_actions) out.
QFunction = Callable[[Any], Any]


#: Fields that older sidecars carry and :meth:`DQNConfig.from_dict` drops: ``torch_threads``
#: (a process-wide thread count the agent set on construction; the command-line tools hold
#: thread counts now, :func:`memcosim.cli.run_cli`).
RETIRED_CONFIG_FIELDS = ("torch_threads",)


@dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters of :class:`DQNAgent` (defaults: the paper's Table 2, see module doc)."""

    gamma: float = 0.99
    lr: float = 0.01
    buffer_size: int = 50_000
    batch_size: int = 64
    learning_starts: int = 1_000
    train_every: int = 1
    target_update_every: int = 400
    target_update_unit: TargetUnit = "env_steps"
    epsilon: EpsilonSchedule = field(default_factory=EpsilonSchedule)
    loss: LossName = "mse"
    huber_delta: float = 1.0
    max_grad_norm: float | None = 10.0
    double: bool = False
    hidden: tuple[int, ...] = (64, 64)
    optimizer: OptimizerName = "adam"

    def __post_init__(self) -> None:
        if isinstance(self.epsilon, dict):
            object.__setattr__(self, "epsilon", EpsilonSchedule.from_dict(self.epsilon))
        if not isinstance(self.epsilon, EpsilonSchedule):
            raise ValueError(f"epsilon must be an EpsilonSchedule, got {self.epsilon!r}")
        object.__setattr__(self, "hidden", tuple(self.hidden))
        if not 0.0 <= _num(self.gamma, "gamma") <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        if not _num(self.lr, "lr") > 0.0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        for name in ("buffer_size", "batch_size", "train_every", "target_update_every"):
            if _int(getattr(self, name), name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if _int(self.learning_starts, "learning_starts") < 0:
            raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts}")
        if self.learning_starts > self.buffer_size:
            raise ValueError(
                f"learning_starts ({self.learning_starts}) must be <= buffer_size "
                f"({self.buffer_size}), or learning would never start"
            )
        if self.target_update_unit not in ("env_steps", "updates"):
            raise ValueError(
                "target_update_unit must be 'env_steps' or 'updates', "
                f"got {self.target_update_unit!r}"
            )
        if self.loss not in ("mse", "huber"):
            raise ValueError(f"loss must be 'mse' or 'huber', got {self.loss!r}")
        if not _num(self.huber_delta, "huber_delta") > 0.0:
            raise ValueError(f"huber_delta must be > 0, got {self.huber_delta}")
        if self.max_grad_norm is not None and not _num(self.max_grad_norm, "max_grad_norm") > 0:
            raise ValueError(f"max_grad_norm must be > 0 or None, got {self.max_grad_norm}")
        if not isinstance(self.double, bool):
            raise ValueError(f"double must be a bool, got {self.double!r}")
        for width in self.hidden:
            if _int(width, "hidden") < 1:
                raise ValueError(f"hidden layer widths must be >= 1, got {self.hidden}")
        if self.optimizer not in ("adam", "rmsprop", "sgd"):
            raise ValueError(
                f"optimizer must be 'adam', 'rmsprop' or 'sgd', got {self.optimizer!r}"
            )

    @property
    def algo(self) -> str:
        """``"ddqn"`` or ``"dqn"``."""
        return "ddqn" if self.double else "dqn"

    def replace(self, **changes: Any) -> DQNConfig:
        """A copy with ``changes`` applied (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (what the checkpoint sidecar stores)."""
        data = dataclasses.asdict(self)
        data["hidden"] = list(self.hidden)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DQNConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them, but for
        :data:`RETIRED_CONFIG_FIELDS`, which are dropped."""
        known = {f.name for f in dataclasses.fields(cls)}
        data = {k: v for k, v in data.items() if k not in RETIRED_CONFIG_FIELDS}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(
                f"unknown DQN config field(s): {', '.join(unknown)} (written by a newer memcosim?)"
            )
        return cls(**data)


def _num(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


def _int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(value)


def build_q_network(
    obs_dim: int, n_actions: int, hidden: Sequence[int] = (64, 64)
) -> nn.Sequential:
    """``Linear → ReLU → … → Linear``: obs_dim inputs, one output per action.

    ``hidden=()`` gives a single linear layer (a linear Q-function).
    """
    layers: list[nn.Module] = []
    width = obs_dim
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, n_actions))
    return nn.Sequential(*layers)


def _make_optimizer(name: str, params: Any, lr: float) -> torch.optim.Optimizer:
    if name == "adam":  # the fused CPU kernel is ~30% faster per update for these small networks
        return torch.optim.Adam(params, lr=lr, fused=True)
    if name == "rmsprop":
        return torch.optim.RMSprop(params, lr=lr)
    return torch.optim.SGD(params, lr=lr)


class DQNAgent:
    """A DQN / Double-DQN agent for a flat (Box) observation and ``n_actions`` discrete actions.

    Parameters
    ----------
    obs_dim
        Length of the (flattened) observation vector.
    n_actions
        Number of discrete actions.
    config
        Hyperparameters; ``None`` for the Table 2 defaults.
    seed
        Seeds the network initialisation, the ε-greedy draws and the replay sampling (each
        from its own stream, so acting greedily does not shift the replay draws).

    Attributes
    ----------
    online, target : torch.nn.Sequential
        The online and target Q-networks.
    replay : ReplayBuffer
    env_steps, updates, episodes : int
        Transitions observed, gradient updates made, episodes finished.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        config: DQNConfig | None = None,
        seed: int = 0,
    ) -> None:
        obs_dim = _int(obs_dim, "obs_dim")
        n_actions = _int(n_actions, "n_actions")
        if obs_dim < 1 or n_actions < 1:
            raise ValueError(f"obs_dim and n_actions must be >= 1, got {obs_dim}, {n_actions}")
        seed = _int(seed, "seed")
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        if config is not None and not isinstance(config, DQNConfig):
            raise ValueError(f"config must be a DQNConfig or None, got {type(config).__name__}")
        self.config = config if config is not None else DQNConfig()
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.seed = seed
        init_ss, act_ss, replay_ss = np.random.SeedSequence(seed).spawn(3)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(init_ss.generate_state(1, dtype=np.uint64)[0] >> 1))
            self.online = build_q_network(obs_dim, n_actions, self.config.hidden)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self.optimizer = _make_optimizer(
            self.config.optimizer, self.online.parameters(), self.config.lr
        )
        self.act_rng = np.random.default_rng(act_ss)
        self.replay = ReplayBuffer(
            self.config.buffer_size, obs_dim, n_actions, np.random.default_rng(replay_ss)
        )
        self.env_steps = 0
        self.updates = 0
        self.episodes = 0
        self._q_function: QFunction | None = None
        self._online_views = LayerViews()
        self._target_views = LayerViews()
        self._numpy_training: tuple[FlatAdam, list[Layer]] | None = None

    # ------------------------------------------------------------------ construction helpers

    @classmethod
    def for_env(cls, env: Any, config: DQNConfig | None = None, seed: int = 0) -> DQNAgent:
        """An agent sized for a gymnasium-style env (Box observation, Discrete actions)."""
        obs_dim, n_actions = env_dims(env)
        return cls(obs_dim, n_actions, config, seed)

    # ------------------------------------------------------------------ acting

    @property
    def epsilon(self) -> float:
        """ε now, from the schedule and the counter it runs on."""
        sched = self.config.epsilon
        return sched(self.episodes if sched.unit == "episodes" else self.env_steps)

    @property
    def q_function(self) -> QFunction | None:
        """The act-time Q-function hook; ``None`` means the online network.

        A replacement receives the observation exactly as given to :meth:`act` or
        :meth:`q_values` (so it may be structured, e.g. per-modality states for
        decision-level fusion) and returns Q values whose last axis has ``n_actions`` entries.
        """
        return self._q_function

    @q_function.setter
    def q_function(self, fn: QFunction | None) -> None:
        if fn is not None and not callable(fn):
            raise ValueError(f"q_function must be callable or None, got {fn!r}")
        self._q_function = fn

    def network_q(self, obs: Any) -> np.ndarray:
        """Q values from the online network: (n_actions,) for one observation, (B, n_actions)
        for a (B, obs_dim) batch."""
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim == 2 and x.shape[1] == self.obs_dim:
            single = False
        elif x.size == self.obs_dim:
            single, x = True, x.reshape(1, self.obs_dim)
        else:
            raise ValueError(
                f"observation of shape {x.shape} does not fit obs_dim = {self.obs_dim}"
            )
        q = self._forward_numpy(self.online, self._online_views, x)
        return q[0] if single else q

    @staticmethod
    def _forward_numpy(net: nn.Module, views: LayerViews, x: np.ndarray) -> np.ndarray:
        """``net(x)`` for a float32 (B, obs_dim) batch, without gradient, as numpy.

        A plain Linear/ReLU network runs in numpy on views of its live parameters
        (:mod:`nav.agents.numpy_mlp`: a quarter of torch's time for one observation); any
        other network through torch.
        """
        layers = views.of(net)
        if layers is None:
            with torch.inference_mode():
                return net(torch.from_numpy(np.ascontiguousarray(x))).numpy()
        return forward(layers, x)[-1]

    def q_values(self, obs: Any) -> np.ndarray:
        """Q values used for acting: the :attr:`q_function` hook if set, else the network."""
        if self._q_function is None:
            return self.network_q(obs)
        q = np.asarray(self._q_function(obs), dtype=np.float64)
        if q.ndim == 0 or q.shape[-1] != self.n_actions:
            raise ValueError(
                f"q_function returned shape {q.shape}; the last axis must have "
                f"n_actions = {self.n_actions} entries"
            )
        return q

    def act(self, obs: Any, epsilon: float | None = None, mask: Any = None) -> int:
        """ε-greedy action for one observation.

        ``epsilon=None`` uses the schedule's current value (:attr:`epsilon`); 0 is greedy.
        ``mask`` (length ``n_actions``, True = allowed) restricts both the random draw and the
        argmax. Ties in the argmax go to the lowest action index.
        """
        eps = self.epsilon if epsilon is None else float(epsilon)
        if not 0.0 <= eps <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        m = None if mask is None else _as_mask(mask, self.n_actions)
        if m is not None and not m.any():
            raise ValueError("action mask allows no action")
        if eps > 0.0 and self.act_rng.random() < eps:
            if m is None:
                return int(self.act_rng.integers(self.n_actions))
            allowed = np.flatnonzero(m)
            return int(allowed[self.act_rng.integers(len(allowed))])
        q = np.asarray(self.q_values(obs), dtype=np.float64).reshape(-1)
        if q.size != self.n_actions:
            raise ValueError(f"act takes one observation; got Q values of shape {q.shape}")
        if m is not None:
            q = np.where(m, q, -np.inf)
        return int(np.argmax(q))

    # ------------------------------------------------------------------ learning

    def observe(
        self,
        obs: Any,
        action: int,
        reward: float,
        next_obs: Any,
        terminated: bool,
        truncated: bool = False,
        next_mask: Any = None,
    ) -> dict[str, float] | None:
        """Record one transition; learn and refresh the target network when due.

        Counts the environment step (and the episode, when ``terminated or truncated``),
        stores the transition, runs :meth:`update` every ``train_every`` steps once the
        buffer holds ``max(learning_starts, batch_size)`` transitions, and copies the online
        network into the target every ``target_update_every`` steps (or updates). Returns the
        update's statistics, or ``None`` when no update ran.
        """
        if next_mask is not None and not terminated:
            m = _as_mask(next_mask, self.n_actions)
            if not m.any():
                raise ValueError("next_mask allows no action in a non-terminal state")
        self.replay.add(obs, action, reward, next_obs, terminated, truncated, next_mask)
        self.env_steps += 1
        if terminated or truncated:
            self.episodes += 1
        stats = None
        cfg = self.config
        if self.env_steps % cfg.train_every == 0 and self.ready_to_learn():
            stats = self.update()
        if cfg.target_update_unit == "env_steps" and self.env_steps % cfg.target_update_every == 0:
            self.sync_target()
        return stats

    def ready_to_learn(self) -> bool:
        """True once the buffer holds ``max(learning_starts, batch_size)`` transitions.

        Counting the buffer (not the step counter) makes a run resumed without its saved
        replay buffer refill it before learning again.
        """
        return len(self.replay) >= max(self.config.learning_starts, self.config.batch_size)

    def train_q(self, obs: torch.Tensor) -> torch.Tensor:
        """Online Q values used for the loss (override to inject noise, etc.)."""
        return self.online(obs)

    def bootstrap_q(self, net: nn.Sequential, next_obs: np.ndarray) -> np.ndarray:
        """Q values of the next states s′ (float32, (B, obs_dim)) that :meth:`td_targets`
        bootstraps from, through ``net`` (:attr:`target`, or :attr:`online` for Double DQN's
        argmax), without gradient, as numpy (override to value s′ otherwise, e.g. on a faulty
        chip)."""
        views = self._online_views if net is self.online else self._target_views
        return self._forward_numpy(net, views, next_obs)

    def td_targets(
        self,
        rewards: Any,
        next_obs: Any,
        terminated: Any,
        next_mask: Any = None,
    ) -> torch.Tensor:
        """TD targets y for a batch (no gradient), float32.

        DQN: y = r + γ·max_a′ Q(s′, a′; θ⁻); Double DQN: y = r + γ·Q(s′, argmax_a′ Q(s′, a′; θ);
        θ⁻). The bootstrap term is dropped where ``terminated``; the max/argmax range over the
        actions ``next_mask`` allows. Q(s′, ·) comes from :meth:`bootstrap_q`.
        """
        r = np.asarray(rewards, dtype=np.float32).reshape(-1)
        s2 = np.asarray(next_obs, dtype=np.float32).reshape(len(r), -1)
        done = np.asarray(terminated, dtype=bool).reshape(-1)
        q_target = self.bootstrap_q(self.target, s2)
        allowed = None if next_mask is None else np.asarray(next_mask, dtype=bool)
        if allowed is not None and allowed.all():  # all allowed: nothing to mask
            allowed = None
        if allowed is not None:
            allowed = allowed.reshape(q_target.shape)
        if self.config.double:
            q_online = self.bootstrap_q(self.online, s2)
            if allowed is not None:
                q_online = np.where(allowed, q_online, -np.inf)
            a_star = q_online.argmax(axis=1)
            next_v = np.take_along_axis(q_target, a_star[:, None], axis=1)[:, 0]
        else:
            if allowed is not None:
                q_target = np.where(allowed, q_target, -np.inf)
            next_v = q_target.max(axis=1)
        next_v = np.where(done, np.float32(0.0), next_v)
        return torch.from_numpy(next_v * np.float32(self.config.gamma) + r)

    def update(self) -> dict[str, float]:
        """One gradient step on a replay minibatch; returns its loss and the gradient norm
        before clipping.

        A plain Linear/ReLU network trained by plain Adam (the default), with neither
        :meth:`train_q` nor :meth:`apply_gradients` overridden, is updated in numpy
        (:mod:`nav.agents.numpy_mlp`: the same arithmetic as autograd and
        ``torch.optim.Adam``, in less than half the time); every other case through torch.
        """
        cfg = self.config
        if len(self.replay) == 0:
            raise ValueError("update: the replay buffer is empty")
        b = self.replay.sample(cfg.batch_size)
        y = self.td_targets(b.rewards, b.next_obs, b.terminated, b.next_mask)
        numpy_training = self._numpy_trainer()
        if numpy_training is None:
            loss, grad_norm = self._torch_step(b, y)
        else:
            loss, grad_norm = self._numpy_step(*numpy_training, b, y.numpy())
        self.updates += 1
        if cfg.target_update_unit == "updates" and self.updates % cfg.target_update_every == 0:
            self.sync_target()
        return {"loss": loss, "grad_norm": grad_norm}

    def _torch_step(self, b: Batch, y: torch.Tensor) -> tuple[float, float]:
        """Loss, autograd and :meth:`apply_gradients`: ``(loss, gradient norm)``."""
        cfg = self.config
        q_all = self.train_q(torch.from_numpy(b.obs))
        q = q_all.gather(1, torch.from_numpy(b.actions).unsqueeze(1)).squeeze(1)
        if cfg.loss == "huber":
            loss = F.huber_loss(q, y, delta=cfg.huber_delta)
        else:
            loss = F.mse_loss(q, y)
        for p in self.trained_parameters():  # Optimizer.zero_grad(set_to_none=True), minus
            p.grad = None  # its profiling hook (8 µs per call)
        loss.backward()
        grad_norm = self.apply_gradients()
        return float(loss.detach()), grad_norm

    def _numpy_trainer(self) -> tuple[list[Layer], FlatAdam, list[Layer]] | None:
        """The online network's layer views, the flat Adam and its per-layer gradient views
        for the numpy update, or ``None`` when it does not apply (:meth:`update`)."""
        cls = type(self)
        if (
            cls.train_q is not DQNAgent.train_q
            or cls.apply_gradients is not DQNAgent.apply_gradients
        ):
            return None
        layers = self._online_views.of(self.online)
        params = self._online_views.parameters
        if layers is None or not FlatAdam.fits(self.optimizer, params):
            return None
        cached = self._numpy_training
        if (
            cached is None
            or cached[0].optimizer is not self.optimizer
            or any(p is not q for p, q in zip(cached[0].params, params, strict=True))
        ):
            adam = FlatAdam(self.optimizer, params)
            views = adam.grad_views([tuple(p.shape) for p in params])
            cached = self._numpy_training = (adam, list(zip(views[::2], views[1::2], strict=True)))
        return layers, *cached

    def _numpy_step(
        self, layers: list[Layer], adam: FlatAdam, grads: list[Layer], b: Batch, y: np.ndarray
    ) -> tuple[float, float]:
        """The loss, its gradient (:func:`~nav.agents.numpy_mlp.backward`), the clip and an
        Adam step, all in numpy: ``(loss, gradient norm before clipping)``.

        Loss on the TD errors e = Q(s, a) − y over B rows: MSE mean(e²), gradient 2e/B; Huber
        mean(½e² if |e| < δ else δ(|e| − ½δ)), gradient clip(e, −δ, δ)/B — as
        ``F.mse_loss`` / ``F.huber_loss``. The clip is :func:`clip_gradients`'s.
        """
        cfg = self.config
        acts = forward(layers, b.obs)
        rows = np.arange(len(y))
        err = acts[-1][rows, b.actions] - y
        dq = np.zeros_like(acts[-1])
        if cfg.loss == "huber":
            delta = np.float32(cfg.huber_delta)
            size = np.abs(err)
            loss = np.where(size < delta, 0.5 * err * err, delta * (size - 0.5 * delta)).mean()
            dq[rows, b.actions] = np.clip(err, -delta, delta) / len(y)
        else:
            loss = np.mean(err * err)
            dq[rows, b.actions] = 2.0 * err / len(y)
        backward(layers, acts, dq, grads)
        norm = float(np.sqrt(np.dot(adam.grad, adam.grad)))
        if cfg.max_grad_norm is not None and norm + 1e-6 > cfg.max_grad_norm:
            adam.grad *= np.float32(cfg.max_grad_norm / (norm + 1e-6))
        adam.step()
        return float(loss), norm

    def apply_gradients(self) -> float:
        """Clip the online network's gradients and take the optimizer step; return the
        gradient norm before clipping. Override to apply updates differently (e.g. as
        programming pulses for in-situ training)."""
        norm = clip_gradients(self.trained_parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        return norm

    def trained_parameters(self) -> list[nn.Parameter]:
        """The parameters the optimizer updates (read from its parameter groups, which is
        ~25× cheaper than ``online.parameters()``)."""
        return [p for group in self.optimizer.param_groups for p in group["params"]]

    def sync_target(self) -> None:
        """Copy the online network's weights into the target network."""
        self.target.load_state_dict(self.online.state_dict())

    # ------------------------------------------------------------------ weights

    def linear_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The online network's ``(weight (out, in), bias (out,))`` pairs, input side first."""
        return [
            (m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy())
            for m in self.online
            if isinstance(m, nn.Linear)
        ]

    # ------------------------------------------------------------------ checkpoints

    def torch_generators(self) -> dict[str, torch.Generator]:
        """The agent's own torch generators by name, saved and restored by checkpoints
        (none here; subclasses that draw noise in training add theirs)."""
        return {}

    def save(
        self,
        path: str | os.PathLike[str],
        *,
        command: str | None = None,
        save_replay: bool = False,
        extra: dict[str, Any] | None = None,
    ) -> Path:
        """Write a checkpoint (the files of :mod:`nav.agents.checkpoint`): the online and
        target networks, the optimizer and the agent's torch generators in the weights file;
        config, counters, ε and the ε-greedy and replay generator states in the sidecar; the
        replay buffer too with ``save_replay``. ``command`` and ``extra`` are recorded.
        Returns the sidecar's path."""
        from nav.agents.checkpoint import write_checkpoint

        tensors = {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generators": {name: g.get_state() for name, g in self.torch_generators().items()},
        }
        meta = {
            "algo": self.config.algo,
            "obs_dim": self.obs_dim,
            "n_actions": self.n_actions,
            "seed": self.seed,
            "config": self.config.to_dict(),
            "counters": {
                "env_steps": self.env_steps,
                "updates": self.updates,
                "episodes": self.episodes,
            },
            "epsilon": self.epsilon,
            "rng": {
                "act": self.act_rng.bit_generator.state,
                "replay": self.replay.rng.bit_generator.state,
            },
        }
        return write_checkpoint(
            path,
            tensors,
            meta,
            command=command,
            replay=self.replay.save if save_replay else None,
            replay_size=len(self.replay),
            extra=extra,
        )

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        *,
        load_replay: bool = True,
        obs_dim: int | None = None,
        n_actions: int | None = None,
        factory: Callable[..., DQNAgent] | None = None,
    ) -> DQNAgent:
        """Rebuild the agent saved at ``path`` (by :meth:`save`), ready to act or to resume
        training: networks, optimizer, generators, counters and — unless ``load_replay`` is
        False — a saved replay buffer. ``obs_dim`` / ``n_actions``, when given, must match the
        checkpoint (:func:`nav.agents.checkpoint.read_checkpoint`). ``factory`` builds the
        agent, called as ``(obs_dim, n_actions, config, seed=...)`` (default: this class).
        Raises :class:`~nav.agents.checkpoint.CheckpointError` naming the file and the
        problem."""
        from nav.agents.checkpoint import (
            CheckpointError,
            read_checkpoint,
            restore_generators,
            restore_module,
        )

        ck = read_checkpoint(path, load_replay=load_replay, obs_dim=obs_dim, n_actions=n_actions)
        meta, where = ck.meta, ck.where
        try:
            config = DQNConfig.from_dict(meta["config"])
        except (TypeError, ValueError) as exc:
            raise CheckpointError(
                f"checkpoint {ck.sidecar!r} has an invalid config: {exc}"
            ) from None
        try:
            agent = (factory or cls)(
                int(meta["obs_dim"]), int(meta["n_actions"]), config, seed=int(meta["seed"])
            )
        except ValueError as exc:
            raise CheckpointError(f"checkpoint {ck.sidecar!r}: {exc}") from None
        for name in ("online", "target"):
            restore_module(getattr(agent, name), ck.tensors.get(name), name, where)
        try:
            agent.optimizer.load_state_dict(ck.tensors["optimizer"])
        except (KeyError, ValueError, RuntimeError) as exc:
            raise CheckpointError(
                f"checkpoint {where!r}: optimizer state does not fit: {exc}"
            ) from None
        restore_generators(agent.torch_generators(), ck.tensors.get("generators", {}), where)
        try:
            counters = meta["counters"]
            agent.env_steps = int(counters["env_steps"])
            agent.updates = int(counters["updates"])
            agent.episodes = int(counters["episodes"])
            agent.act_rng.bit_generator.state = meta["rng"]["act"]
            agent.replay.rng.bit_generator.state = meta["rng"]["replay"]
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(
                f"checkpoint {ck.sidecar!r}: bad counters or rng state: {exc}"
            ) from None
        if ck.replay is not None:
            try:
                agent.replay.load(ck.replay)
            except ValueError as exc:
                raise CheckpointError(str(exc)) from None
        return agent


def clip_gradients(params: Iterable[nn.Parameter], max_norm: float | None) -> float:
    """Scale the gradients of ``params`` to a total 2-norm of at most ``max_norm`` (``None``:
    no limit); return the norm before clipping.

    The same result as :func:`torch.nn.utils.clip_grad_norm_` (scale max_norm/(‖g‖ + 1e-6)
    when that is below 1), but the scaling is skipped when it would be 1: most updates are not
    clipped, and skipping saves five tensor operations per update (~40 µs here, ~4 % of a
    training step).
    """
    params = [p for p in params if p.grad is not None]
    total = nn.utils.get_total_norm([p.grad for p in params if p.grad is not None], foreach=True)
    norm = float(total)
    if max_norm is not None and norm + 1e-6 > max_norm:
        nn.utils.clip_grads_with_norm_(params, max_norm, total, foreach=True)
    return norm


def env_dims(env: Any) -> tuple[int, int]:
    """``(obs_dim, n_actions)`` of an env with a Box-like observation and Discrete-like action
    space (anything with ``observation_space.shape`` and ``action_space.n``)."""
    obs_space = getattr(env, "observation_space", None)
    act_space = getattr(env, "action_space", None)
    shape = getattr(obs_space, "shape", None)
    n = getattr(act_space, "n", None)
    if shape is None or len(shape) == 0:
        raise ValueError(f"the env's observation space {obs_space!r} is not a Box with a shape")
    if n is None:
        raise ValueError(f"the env's action space {act_space!r} is not Discrete")
    if int(getattr(act_space, "start", 0)) != 0:
        raise ValueError("the env's Discrete action space must start at 0")
    return int(np.prod(shape)), int(n)
