"""Inference engines for the student policy, tuned for a network of a few 128-wide layers.

For one observation the framework costs more than the arithmetic: eager PyTorch spent about
40 us (v-ppo) to 185 us (la-ppo) here, mostly in dispatch; TorchScript 31 / 86 us;
numpy products on preallocated buffers 8-30 us (bench/decide_latency.py). So the default engine
compiles ``StudentPolicy`` into numpy: buffers allocated once per model for single decisions,
batches allocate their own. An engine is not thread-safe: the service calls it from its event
loop only (a reload builds and checks a *new* engine in a worker thread).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

import numpy as np
import torch

from telldrive.rl.networks import StudentPolicy


class Forward(NamedTuple):
    logits: np.ndarray  # [B, A] float32
    value: np.ndarray  # [B] float32


class Engine(Protocol):
    name: str
    n_actions: int

    def one(self) -> Forward:
        """The observation in ``self.input`` (write it there first); results in reused buffers."""
        ...

    def batch(self, obs: np.ndarray) -> Forward:
        """[B, *shape] observations; fresh arrays."""
        ...

    @property
    def input(self) -> np.ndarray:
        """The preallocated [1, *shape] float32 input buffer of ``one``."""
        ...


def _w(sd: dict[str, torch.Tensor], name: str) -> np.ndarray:
    return np.ascontiguousarray(sd[name].detach().cpu().numpy().astype(np.float32))


class NumpyEngine:
    """The policy as numpy products. Same maths as ``StudentPolicy.forward`` (networks.py)."""

    name = "numpy"

    def __init__(self, policy: StudentPolicy, shape: tuple[int, ...]) -> None:
        sd = policy.state_dict()
        self.n_actions = policy.n_actions
        self.obs_dim = policy.obs_dim
        self.fused = policy.f_t is not None
        hidden = sd["f_s.0.weight"].shape[0]
        if self.fused:
            assert policy.attention is not None
            self.heads, self.d = policy.attention.heads, policy.attention.d
            # f_S and f_T read the same input: one product for both first layers.
            self.w1 = np.concatenate([_w(sd, "f_s.0.weight"), _w(sd, "f_t.0.weight")]).T.copy()
            self.b1 = np.concatenate([_w(sd, "f_s.0.bias"), _w(sd, "f_t.0.bias")])
            self.w2_s, self.b2_s = _w(sd, "f_s.2.weight").T.copy(), _w(sd, "f_s.2.bias")
            self.w2_t, self.b2_t = _w(sd, "f_t.2.weight").T.copy(), _w(sd, "f_t.2.bias")
            self.w_q = _w(sd, "attention.w_q.weight").T.copy()
            # keys and values of a token in one product: [H, 2 * heads * d]
            self.w_kv = np.concatenate(
                [_w(sd, "attention.w_k.weight"), _w(sd, "attention.w_v.weight")]
            ).T.copy()
            self.w_o, self.b_o = (
                _w(sd, "attention.w_o.weight").T.copy(),
                _w(sd, "attention.w_o.bias"),
            )
        else:
            self.w1, self.b1 = _w(sd, "f_s.0.weight").T.copy(), _w(sd, "f_s.0.bias")
            self.w2_s, self.b2_s = _w(sd, "f_s.2.weight").T.copy(), _w(sd, "f_s.2.bias")
        # policy and value heads in one product: [H, A + 1]
        self.w_head = np.concatenate([_w(sd, "pi.weight"), _w(sd, "v.weight")]).T.copy()
        self.b_head = np.concatenate([_w(sd, "pi.bias"), _w(sd, "v.bias")])
        self.hidden = hidden
        self._input = np.zeros((1, *shape), dtype=np.float32)
        self._x = self._input.reshape(1, -1)
        self._h1 = np.zeros((1, self.w1.shape[1]), dtype=np.float32)
        self._hs = np.zeros((1, hidden), dtype=np.float32)
        self._out = np.zeros((1, self.n_actions + 1), dtype=np.float32)
        if self.fused:
            self._ht = np.zeros((1, hidden), dtype=np.float32)
            # one observation: both second layers write into one row [h_S | h_T], so that
            # [h_S; h_T] (the two attention tokens) is a free reshape of it.
            self.b2_st = np.concatenate([self.b2_s, self.b2_t])
            self._hst = np.zeros((1, 2 * hidden), dtype=np.float32)
            # Attention over two tokens, reassociated (same maths, half the weights to stream):
            # score_x,h = (h_S W_Q,h) . (x W_K,h) = (h_S A_h) . x with A_h = W_Q,h W_K,h^T / sqrt(d)
            # output   = sum_h sum_x alpha_x,h (x W_V,h) W_O,h = sum_h sum_x alpha_x,h x B_h
            # with B_h = W_V,h W_O,h. A and B are [H, heads * H]: two products per decision.
            heads, d = self.heads, self.d
            wq, wk = self.w_q.reshape(hidden, heads, d), self.w_kv[:, : heads * d]
            wv, wo = self.w_kv[:, heads * d :].reshape(hidden, heads, d), self.w_o
            wk = wk.reshape(hidden, heads, d)
            scale = 1.0 / math.sqrt(d)
            a = [wq[:, h, :] @ wk[:, h, :].T * scale for h in range(heads)]
            b = [wv[:, h, :] @ wo[h * d : (h + 1) * d, :] for h in range(heads)]
            self.a_cat = np.concatenate(a, axis=1).astype(np.float32)  # [H, heads * H]
            self.b_cat = np.concatenate(b, axis=1).astype(np.float32)  # [H, heads * H]
            self._u = np.zeros((1, heads * hidden), dtype=np.float32)
            self._y = np.zeros((2, heads * hidden), dtype=np.float32)
            self._h = np.zeros((1, hidden), dtype=np.float32)

    @property
    def input(self) -> np.ndarray:
        return self._input

    def _trunk(self, x: np.ndarray, one: bool) -> np.ndarray:
        h1 = np.matmul(x, self.w1, out=self._h1 if one else None)
        h1 += self.b1
        np.tanh(h1, out=h1)
        hid = self.hidden
        h_s = np.matmul(h1[:, :hid], self.w2_s, out=self._hs if one else None)
        h_s += self.b2_s
        np.tanh(h_s, out=h_s)
        if not self.fused:
            return h_s
        h_t = np.matmul(h1[:, hid:], self.w2_t, out=self._ht if one else None)
        h_t += self.b2_t
        np.tanh(h_t, out=h_t)
        # FusionAttention with the two tokens {h_T, h_S}: per head a softmax over 2 scores.
        b, heads, d = x.shape[0], self.heads, self.d
        q = (h_s @ self.w_q).reshape(b, heads, d)
        kv_t = (h_t @ self.w_kv).reshape(b, 2, heads, d)
        kv_s = (h_s @ self.w_kv).reshape(b, 2, heads, d)
        scale = 1.0 / math.sqrt(d)
        s_t = np.einsum("bhd,bhd->bh", q, kv_t[:, 0]) * scale
        s_s = np.einsum("bhd,bhd->bh", q, kv_s[:, 0]) * scale
        alpha_t = 1.0 / (1.0 + np.exp(s_s - s_t))  # softmax over {t, s}: weight on h_T
        fused = alpha_t[..., None] * kv_t[:, 1] + (1.0 - alpha_t)[..., None] * kv_s[:, 1]
        h = fused.reshape(b, heads * d).astype(np.float32, copy=False) @ self.w_o
        h += self.b_o
        h += h_s
        return h

    def _head(self, h: np.ndarray, one: bool) -> Forward:
        out = np.matmul(h, self.w_head, out=self._out if one else None)
        out += self.b_head
        return Forward(out[:, : self.n_actions], out[:, self.n_actions])

    def _fused_one(self) -> np.ndarray:
        hid, heads = self.hidden, self.heads
        h1 = np.matmul(self._x, self.w1, out=self._h1)
        h1 += self.b1
        np.tanh(h1, out=h1)
        hst = self._hst  # [h_S | h_T]
        np.matmul(h1[:, :hid], self.w2_s, out=hst[:, :hid])
        np.matmul(h1[:, hid:], self.w2_t, out=hst[:, hid:])
        hst += self.b2_st
        np.tanh(hst, out=hst)
        h_s = hst[:, :hid]
        tokens = hst.reshape(2, hid)  # rows: h_S, h_T
        u = np.matmul(h_s, self.a_cat, out=self._u).reshape(heads, hid)
        scores = (tokens[:, None, :] * u).sum(axis=-1)  # [2 tokens, heads]
        alpha = np.exp(scores - scores.max(axis=0))
        alpha /= alpha.sum(axis=0)
        y = np.matmul(tokens, self.b_cat, out=self._y).reshape(2, heads, hid)
        h = self._h
        np.einsum("xh,xhk->k", alpha, y, out=h[0])
        h += self.b_o
        h += h_s
        return h

    def one(self) -> Forward:
        if self.fused:
            return self._head(self._fused_one(), True)
        return self._head(self._trunk(self._x, True), True)

    def batch(self, obs: np.ndarray) -> Forward:
        x = np.ascontiguousarray(obs, dtype=np.float32).reshape(obs.shape[0], -1)
        return self._head(self._trunk(x, False), False)


class TorchEngine:
    """Eager PyTorch under ``inference_mode`` (one thread is set by the service)."""

    name = "torch"

    def __init__(self, policy: StudentPolicy, shape: tuple[int, ...]) -> None:
        self.policy = policy.eval()
        for p in self.policy.parameters():
            p.requires_grad_(False)
        self.n_actions = policy.n_actions
        self._input = np.zeros((1, *shape), dtype=np.float32)
        self._tensor = torch.from_numpy(self._input)  # shares memory with the buffer

    @property
    def input(self) -> np.ndarray:
        return self._input

    def _run(self, x: torch.Tensor) -> Forward:
        with torch.inference_mode():
            out = self.policy(x)
        return Forward(out.logits.numpy(), out.value.numpy())

    def one(self) -> Forward:
        return self._run(self._tensor)

    def batch(self, obs: np.ndarray) -> Forward:
        return self._run(torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)))


def build_engine(kind: str, policy: StudentPolicy, shape: tuple[int, ...]) -> Engine:
    if kind == "numpy":
        return NumpyEngine(policy, shape)
    if kind == "torch":
        return TorchEngine(policy, shape)
    raise ValueError(f"unknown engine {kind!r}; expected numpy or torch")


def softmax(logits: np.ndarray) -> np.ndarray:
    """Probabilities in float64 along the last axis (one row: a cheaper path)."""
    z = logits.astype(np.float64)
    if z.ndim == 1:
        z -= z.max()
        np.exp(z, out=z)
        z /= z.sum()
        return z
    z -= z.max(axis=-1, keepdims=True)
    np.exp(z, out=z)
    z /= z.sum(axis=-1, keepdims=True)
    return z
