"""The plain ``Linear → ReLU → … → Linear`` Q-network in numpy: forward, backward, Adam.

Why numpy beside torch: at DQN's sizes (batch 64 through a 331-64-64-6 network) each torch
operation costs ~5–10 µs of dispatch, more than its arithmetic, and one update is ~95 of them
(forward, autograd's backward, the clip, ``Optimizer.step``'s bookkeeping). numpy's cost per
operation is ~1 µs, and writing the gradients into one flat buffer turns the clip's norm and
Adam's element-wise step into a handful of operations over all parameters at once. The same
update then takes less than half the time (``benchmarks/bench_train.py``).

Everything here works on numpy *views* of the torch parameters and of the torch optimizer's
state, so the torch modules stay the source of truth: ``state_dict``, checkpoints, the
accelerator's weight mapping and the torch training path all see the same numbers.

Equations (one minibatch of B rows; h₀ = x, h_k = max(h_{k−1}·W_kᵀ + b_k, 0) for k < L and
Q = h_{L−1}·W_Lᵀ + b_L; δ_L = ∂loss/∂Q):

- ∂loss/∂W_k = δ_kᵀ·h_{k−1},  ∂loss/∂b_k = Σ_rows δ_k,
  δ_{k−1} = (δ_k·W_k) ⊙ [h_{k−1} > 0]   (the ReLU's derivative, as torch takes it: 0 at 0)
- Adam (Kingma & Ba 2015, as ``torch.optim.Adam`` with ``weight_decay=0``, no AMSGrad):
  t ← t + 1, m ← β₁·m + (1 − β₁)·g, v ← β₂·v + (1 − β₂)·g²,
  θ ← θ − (lr/(1 − β₁ᵗ))·m / (√v/√(1 − β₂ᵗ) + ε)

Adam's step runs with subnormal floats flushed to zero (:func:`subnormals_flushed`): the first
moment of a parameter whose gradient has stopped (the weights of a dead ReLU unit) decays by
β₁ per step through the subnormal range (1.2e-38 down to 1.4e-45, about 150 steps), and on
this CPU a multiply or divide that reads and writes subnormals costs ~40× a normal one (130 µs
against 3.5 µs per pass over 26k floats). That made a step ~320 µs instead of ~100 µs in the
stretches of a run where many moments were subnormal. A moment that small moves its weight by
lr·m/ε < 1e-30 (ε = 1e-8), far below float32 resolution, so flushing changes no update.
torch computes m as a lerp, m + (1 − β₁)(g − m), the same but for rounding (~1e-6 relative
here); we use the product form because under flushing the lerp's last increments round to
zero and m stalls near 1e-37 instead of decaying to 0 as torch's does.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import TypeGuard

import numpy as np
import torch
from torch import nn

#: ``(W (out, in), b (out,))`` numpy views of one Linear layer's parameters.
Layer = tuple[np.ndarray, np.ndarray]

_SUBNORMAL = np.float32(1e-39)


def flushing_subnormals() -> bool:
    """Whether this thread flushes subnormal floats to zero (FTZ/DAZ): torch can set the mode
    but not report it, so test it — a subnormal operand then reads, or its product rounds, to 0."""
    return bool(_SUBNORMAL * np.float32(1.0) == 0.0)


@contextlib.contextmanager
def subnormals_flushed() -> Iterator[None]:
    """Flush subnormal floats to zero on this thread inside the block (through
    ``torch.set_flush_denormal``; numpy runs on the same thread's FPU mode), then restore the
    mode found. Without CPU support (``set_flush_denormal`` returns False) nothing changes."""
    if flushing_subnormals():
        yield
        return
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


def plain_linears(net: nn.Module) -> list[nn.Linear] | None:
    """The Linear layers of a float32 CPU ``Linear → ReLU → … → Linear`` Sequential (biases
    on), else ``None``."""
    if not isinstance(net, nn.Sequential) or len(net) % 2 == 0:
        return None
    modules = list(net)
    linears = [m for m in modules[::2] if type(m) is nn.Linear and m.bias is not None]
    if len(linears) != len(modules[::2]):
        return None
    if not all(type(m) is nn.ReLU for m in modules[1::2]):
        return None
    params = [p for m in linears for p in (m.weight, m.bias)]
    if any(p.dtype != torch.float32 or p.device.type != "cpu" for p in params):
        return None
    return linears


class LayerViews:
    """numpy views of a network's Linear layers, rebuilt only when they go stale.

    :meth:`of` returns the views of a plain Linear/ReLU network (:func:`plain_linears`), or
    ``None`` for any other network. The views share the parameters' storage, so in-place
    changes (optimizer steps, ``load_state_dict``) are seen without copying; replacing the
    network, one of its layers, one of its parameters or a parameter's storage (``.data =``,
    ``.double()``) makes the next call rebuild them.
    """

    def __init__(self) -> None:
        self._key: tuple[int, ...] = ()
        self._held: list[object] = []  # keeps the objects behind the key's ids alive
        self._params: list[torch.Tensor] = []
        self._layers: list[Layer] | None = None

    def of(self, net: nn.Module) -> list[Layer] | None:
        """The ``(W, b)`` views of ``net``'s layers, input side first, or ``None``."""
        key = _identity_key(net)
        if key != self._key:
            linears = plain_linears(net)
            self._key = key
            self._held = [net, *(net if isinstance(net, nn.Sequential) else ())]
            self._params = [p for m in linears or () for p in (m.weight, m.bias)]
            self._layers = None
            if linears is not None:
                self._layers = [
                    (m.weight.detach().numpy(), m.bias.detach().numpy()) for m in linears
                ]
        return self._layers

    @property
    def parameters(self) -> list[torch.Tensor]:
        """The parameters behind the current views (``[W₁, b₁, W₂, …]``; empty for ``None``)."""
        return self._params


def _identity_key(net: nn.Module) -> tuple[int, ...]:
    """What decides whether cached views are current: the ids of the network, its layers and
    their parameters, and the parameters' storage addresses."""
    key = [id(net)]
    if isinstance(net, nn.Sequential):
        for m in net:
            key.append(id(m))
            if type(m) is nn.Linear:
                for p in (m.weight, m.bias):
                    key += (id(p), 0 if p is None else p.data_ptr())
    return tuple(key)


def forward(layers: Sequence[Layer], x: np.ndarray) -> list[np.ndarray]:
    """The activations ``[h₀ = x, h₁, …, h_L = Q]`` of a Linear/ReLU stack (module doc):
    (B, in) → … → (B, out)."""
    acts = [x]
    for k, (w, b) in enumerate(layers):
        h = acts[-1] @ w.T
        h += b
        if k < len(layers) - 1:
            np.maximum(h, 0.0, out=h)
        acts.append(h)
    return acts


def backward(
    layers: Sequence[Layer],
    acts: Sequence[np.ndarray],
    dq: np.ndarray,
    grads: Sequence[Layer],
) -> None:
    """Write ∂loss/∂W_k and ∂loss/∂b_k into ``grads`` (same shapes as ``layers``), given the
    activations from :func:`forward` and ``dq`` = ∂loss/∂Q (B, out) (module doc)."""
    delta = dq
    for k in range(len(layers) - 1, -1, -1):
        g_w, g_b = grads[k]
        np.matmul(delta.T, acts[k], out=g_w)
        np.sum(delta, axis=0, out=g_b)
        if k > 0:
            delta = delta @ layers[k][0]
            delta *= acts[k] > 0.0


class FlatAdam:
    """Adam over a flat gradient buffer, its moments kept in a ``torch.optim.Adam``'s state.

    The optimizer's per-parameter ``exp_avg`` / ``exp_avg_sq`` become views of two flat
    buffers (their values kept), so one :meth:`step` is a few whole-buffer operations and the
    optimizer's ``state_dict`` — what checkpoints save — stays exact. A state replaced from
    outside (``optimizer.load_state_dict``) is re-flattened on the next step.

    :meth:`fits` says whether an optimizer is one this class reproduces exactly: a single
    parameter group of plain Adam (no weight decay, AMSGrad, maximisation or a tensor lr).
    """

    def __init__(self, optimizer: torch.optim.Adam, params: Sequence[torch.Tensor]) -> None:
        self.optimizer = optimizer
        self.params = list(params)
        self._numpy_params = [p.detach().numpy().reshape(-1) for p in self.params]
        sizes = [p.numel() for p in self.params]
        self._slices = [slice(a - n, a) for a, n in zip(np.cumsum(sizes), sizes, strict=True)]
        total = sum(sizes)
        #: The flat gradient buffer :meth:`step` reads; :meth:`grad_views` shapes it per parameter.
        self.grad = np.zeros(total, dtype=np.float32)
        self._m = torch.zeros(total)
        self._v = torch.zeros(total)
        self._m_np, self._v_np = self._m.numpy(), self._v.numpy()
        self._tmp = np.empty(total, dtype=np.float32)
        self._views: list[tuple[torch.Tensor, np.ndarray]] = []
        self._flatten_state()

    @staticmethod
    def fits(
        optimizer: torch.optim.Optimizer, params: Sequence[torch.Tensor]
    ) -> TypeGuard[torch.optim.Adam]:
        """True when ``optimizer`` is plain single-group Adam over exactly ``params``."""
        if type(optimizer) is not torch.optim.Adam or len(optimizer.param_groups) != 1:
            return False
        group = optimizer.param_groups[0]
        return (
            len(group["params"]) == len(params)
            and all(p is q for p, q in zip(group["params"], params, strict=True))
            and group["weight_decay"] == 0
            and not group["amsgrad"]
            and not group["maximize"]
            and not isinstance(group["lr"], torch.Tensor)
        )

    def grad_views(self, shapes: Sequence[tuple[int, ...]]) -> list[np.ndarray]:
        """Views of :attr:`grad`, one per parameter, in the given shapes."""
        return [self.grad[s].reshape(shape) for s, shape in zip(self._slices, shapes, strict=True)]

    def step(self) -> None:
        """One Adam step (module doc) with :attr:`grad` as the gradient and the group's
        current lr, betas and eps, subnormals flushed."""
        if not self._state_is_flat():
            self._flatten_state()
        with subnormals_flushed():
            self._step()

    def _step(self) -> None:
        group = self.optimizer.param_groups[0]
        beta1, beta2 = group["betas"]
        for _, step in self._views:  # torch keeps one step count per parameter
            step += 1.0
        t = float(self._views[0][1])
        g, m, v, tmp = self.grad, self._m_np, self._v_np, self._tmp
        m *= beta1  # not torch's lerp (module doc)
        np.multiply(g, 1.0 - beta1, out=tmp)
        m += tmp
        v *= beta2
        np.multiply(g, g, out=tmp)
        tmp *= 1.0 - beta2
        v += tmp
        np.sqrt(v, out=tmp)
        tmp *= 1.0 / np.sqrt(1.0 - beta2**t)
        tmp += group["eps"]
        np.divide(m, tmp, out=tmp)
        tmp *= group["lr"] / (1.0 - beta1**t)
        for p, s in zip(self._numpy_params, self._slices, strict=True):
            p -= tmp[s]

    def _state_is_flat(self) -> bool:
        state = self.optimizer.state
        return len(self._views) == len(self.params) and all(
            state.get(p, {}).get("exp_avg") is m
            for p, (m, _) in zip(self.params, self._views, strict=True)
        )

    def _flatten_state(self) -> None:
        """Point the optimizer's state at the flat buffers, keeping the values it had (a
        fresh state starts at step 0 with zero moments, as torch's does)."""
        state = self.optimizer.state
        self._views = []
        for p, s in zip(self.params, self._slices, strict=True):
            entry = state.get(p, {})
            m, v = self._m[s].view_as(p), self._v[s].view_as(p)
            for flat, key in ((m, "exp_avg"), (v, "exp_avg_sq")):
                if key in entry:
                    flat.copy_(entry[key])
                else:
                    flat.zero_()
            step = torch.tensor(float(entry.get("step", 0.0)), dtype=torch.float32)
            state[p] = {"step": step, "exp_avg": m, "exp_avg_sq": v}
            self._views.append((m, step.numpy()))
