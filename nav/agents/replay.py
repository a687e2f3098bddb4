"""Uniform experience replay: a fixed-capacity ring of transitions in numpy arrays.

Each transition is (s, a, r, s′, terminated, truncated, mask′) where mask′ marks the actions
allowed in s′ (all allowed when the environment gives no mask). Only ``terminated`` cuts the
bootstrap in the TD target; ``truncated`` is kept for bookkeeping — a time-limit cut is not a
property of the state, so its s′ is bootstrapped like any other. For that to be right, s′
must be the observation ``step`` returned, not the one the following ``reset`` returns.

When full, the oldest transition is overwritten. :meth:`ReplayBuffer.sample` draws indices
uniformly with replacement from the stored transitions, with the generator it was given, so
a seeded buffer samples reproducibly.

>>> import numpy as np
>>> buf = ReplayBuffer(capacity=3, obs_dim=2, n_actions=2, rng=np.random.default_rng(0))
>>> for k in range(5):
...     _ = buf.add([k, k], 0, float(k), [k + 1, k + 1], terminated=False)
>>> len(buf), sorted(buf.rewards.tolist())
(3, [2.0, 3.0, 4.0])
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

#: Format tag stored in a saved buffer, checked on load.
REPLAY_FORMAT = "memcosim.replay/1"


@dataclass(frozen=True)
class Batch:
    """A sampled minibatch; row i of every array is one transition."""

    obs: np.ndarray  # (B, obs_dim) float32
    actions: np.ndarray  # (B,) int64
    rewards: np.ndarray  # (B,) float32
    next_obs: np.ndarray  # (B, obs_dim) float32
    terminated: np.ndarray  # (B,) bool
    truncated: np.ndarray  # (B,) bool
    next_mask: np.ndarray  # (B, n_actions) bool
    indices: np.ndarray  # (B,) int64, positions in the ring


class ReplayBuffer:
    """Ring buffer of transitions for off-policy learning.

    Parameters
    ----------
    capacity
        Maximum number of transitions kept (≥ 1).
    obs_dim, n_actions
        Observation length and number of discrete actions.
    rng
        Generator used by :meth:`sample`.
    """

    def __init__(
        self, capacity: int, obs_dim: int, n_actions: int, rng: np.random.Generator
    ) -> None:
        for name, value in (("capacity", capacity), ("obs_dim", obs_dim), ("n_actions", n_actions)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"replay {name} must be an integer >= 1, got {value!r}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.n_actions = int(n_actions)
        self.rng = rng
        self.obs = np.zeros((self.capacity, self.obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((self.capacity, self.obs_dim), dtype=np.float32)
        self.actions = np.zeros(self.capacity, dtype=np.int64)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=bool)
        self.truncated = np.zeros(self.capacity, dtype=bool)
        self.next_mask = np.ones((self.capacity, self.n_actions), dtype=bool)
        self.pos = 0  # where the next transition goes
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        action: int,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool = False,
        next_mask: np.ndarray | None = None,
    ) -> int:
        """Store one transition; return the ring position it went to."""
        obs_a = np.asarray(obs, dtype=np.float32).reshape(-1)
        next_a = np.asarray(next_obs, dtype=np.float32).reshape(-1)
        if obs_a.size != self.obs_dim or next_a.size != self.obs_dim:
            raise ValueError(
                f"replay: observation has {obs_a.size} / {next_a.size} values, "
                f"expected obs_dim = {self.obs_dim}"
            )
        a = int(action)
        if not 0 <= a < self.n_actions:
            raise ValueError(f"replay: action {action!r} outside [0, {self.n_actions})")
        i = self.pos
        self.obs[i] = obs_a
        self.next_obs[i] = next_a
        self.actions[i] = a
        self.rewards[i] = float(reward)
        self.terminated[i] = bool(terminated)
        self.truncated[i] = bool(truncated)
        if next_mask is None:
            self.next_mask[i] = True
        else:
            self.next_mask[i] = _as_mask(next_mask, self.n_actions)
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` transitions drawn uniformly, with replacement, from those stored."""
        if self.size == 0:
            raise ValueError("replay: cannot sample from an empty buffer")
        if batch_size < 1:
            raise ValueError(f"replay: batch_size must be >= 1, got {batch_size}")
        idx = self.rng.integers(0, self.size, size=batch_size)
        return self._batch(idx)

    def _batch(self, idx: np.ndarray) -> Batch:
        # take() gathers rows like fancy indexing, with less overhead per call
        return Batch(
            obs=self.obs.take(idx, axis=0),
            actions=self.actions.take(idx),
            rewards=self.rewards.take(idx),
            next_obs=self.next_obs.take(idx, axis=0),
            terminated=self.terminated.take(idx),
            truncated=self.truncated.take(idx),
            next_mask=self.next_mask.take(idx, axis=0),
            indices=idx,
        )

    def chronological(self) -> np.ndarray:
        """Ring positions of the stored transitions, oldest first."""
        if self.size < self.capacity:
            return np.arange(self.size)
        return (np.arange(self.capacity) + self.pos) % self.capacity

    # ------------------------------------------------------------------ persistence

    def save(self, file: str | os.PathLike[str] | BinaryIO) -> None:
        """Write the stored transitions (oldest first) as a compressed ``.npz``.

        ``file`` is a path or a binary file object.
        """
        order = self.chronological()
        arrays = {
            "format": np.array(REPLAY_FORMAT),
            "obs": self.obs[order],
            "next_obs": self.next_obs[order],
            "actions": self.actions[order],
            "rewards": self.rewards[order],
            "terminated": self.terminated[order],
            "truncated": self.truncated[order],
            "next_mask": self.next_mask[order],
        }
        if isinstance(file, (str, os.PathLike)):
            with open(file, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        else:
            np.savez_compressed(file, **arrays)

    def load(self, path: str | os.PathLike[str]) -> None:
        """Replace the contents with a buffer saved by :meth:`save`.

        The saved transitions are appended oldest first, so if there are more than the
        capacity only the newest are kept. Raises ``ValueError`` naming the file when it is
        unreadable or was saved for another observation or action size.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (OSError, ValueError, EOFError) as exc:
            raise ValueError(f"cannot read replay buffer {str(path)!r}: {exc}") from None
        fmt = str(arrays.get("format", ""))
        if fmt != REPLAY_FORMAT:
            raise ValueError(
                f"replay buffer {str(path)!r} has format {fmt or 'unknown'!r}, "
                f"expected {REPLAY_FORMAT!r}"
            )
        keys = ("obs", "next_obs", "actions", "rewards", "terminated", "truncated", "next_mask")
        missing = [k for k in keys if k not in arrays]
        if missing:
            raise ValueError(f"replay buffer {str(path)!r} lacks {', '.join(missing)}")
        n = len(arrays["actions"])
        expected = {
            "obs": (n, self.obs_dim),
            "next_obs": (n, self.obs_dim),
            "rewards": (n,),
            "terminated": (n,),
            "truncated": (n,),
            "next_mask": (n, self.n_actions),
        }
        for key, shape in expected.items():
            if arrays[key].shape != shape:
                raise ValueError(
                    f"replay buffer {str(path)!r}: {key} has shape {arrays[key].shape}, "
                    f"expected {shape} (obs_dim {self.obs_dim}, n_actions {self.n_actions})"
                )
        if n and (arrays["actions"].min() < 0 or arrays["actions"].max() >= self.n_actions):
            raise ValueError(f"replay buffer {str(path)!r}: actions outside [0, {self.n_actions})")
        keep = slice(max(0, n - self.capacity), n)
        m = keep.stop - keep.start
        self.pos = m % self.capacity
        self.size = m
        self.obs[:m] = arrays["obs"][keep]
        self.next_obs[:m] = arrays["next_obs"][keep]
        self.actions[:m] = arrays["actions"][keep]
        self.rewards[:m] = arrays["rewards"][keep]
        self.terminated[:m] = arrays["terminated"][keep]
        self.truncated[:m] = arrays["truncated"][keep]
        self.next_mask[:m] = arrays["next_mask"][keep]


def _as_mask(mask: np.ndarray, n_actions: int) -> np.ndarray:
    """Validate an action mask: bool-like, length ``n_actions`` (True = allowed)."""
    m = np.asarray(mask)
    if m.shape != (n_actions,):
        raise ValueError(f"action mask has shape {m.shape}, expected ({n_actions},)")
    if m.dtype != bool:
        if not np.isin(m, (0, 1)).all():
            raise ValueError("action mask must hold booleans (or 0/1)")
        m = m.astype(bool)
    return m
