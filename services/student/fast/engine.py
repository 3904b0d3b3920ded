"""The numpy engine: the student policy compiled for a network of a few 128-wide layers.

For one observation the framework costs more than the arithmetic, and inside a server (between
the HTTP parser, the event loop and the client on the same cores) every numpy call costs two to
four times what it costs in a tight loop: caches and branch predictors are cold. Eager PyTorch
spends tens (v-ppo) to hundreds (la-ppo) of microseconds, mostly in dispatch, TorchScript about
half that. So the default engine compiles ``StudentPolicy`` into as few numpy calls as the maths
allows, on buffers allocated once per model (bench/decide_latency.py):

- biases ride in the products: the input buffer ends with a constant 1 and each weight matrix
  with its bias row, so a layer is one ``dot`` (two for la-ppo's second layer, one per encoder:
  half the weights of one block-diagonal product, which measured slower in the server) and one
  ``tanh``;
- the first layer has one extra output column of zero weights: 0 for a finite observation, NaN
  when an entry is infinite (a number past float32), and the next layer's zero weights on it
  spread that NaN to every output. A non-finite input therefore shows as non-finite outputs, which
  the caller checks anyway: no separate pass over the input;
- la-ppo: the attention over its two tokens {h_S, h_T} is reassociated. Per head the score of
  token x is (h_S W_Q,h) . (x W_K,h) / sqrt(d) = (h_S A_h) . x with A_h = W_Q,h W_K,h^T / sqrt(d),
  and the policy and value heads are linear in the fused output, so W_V,h W_O,h W_head = C_h folds
  the values, the output projection and both heads into [H, A + 1]: after the two encoders, one
  product of the two tokens with [A | C | W_head] gives h_S A_h, every token's C_h projection and
  h_S W_head; one more gives the scores, and the rest is a few dozen scalars, done in Python.
  The folded matrices are computed in float64, stored in float32.

``values()`` is the served call (Python floats out); ``one()`` wraps it in arrays. Batches
(``batch``) run the layers as written, on their own arrays. The readable reference is
``TorchEngine`` (services/student/engine.py): tests check this engine against it for every
algorithm, width and head count."""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import numpy as np
import torch

from services.student.engine import Forward
from telldrive.rl.networks import StudentPolicy


def _w(sd: dict[str, torch.Tensor], name: str) -> np.ndarray:
    return np.ascontiguousarray(sd[name].detach().cpu().numpy().astype(np.float32))


def _f64(sd: dict[str, torch.Tensor], name: str) -> np.ndarray:
    return sd[name].detach().cpu().double().numpy()


def _stack(*rows: np.ndarray) -> np.ndarray:
    """Matrices and bias rows stacked, in float32, C order."""
    return np.ascontiguousarray(np.vstack([np.atleast_2d(r) for r in rows]), dtype=np.float32)


class _Program:
    """One observation through the policy in a handful of numpy calls (see the module doc).

    The calls are bound once (``functools.partial`` of ``ndarray.dot`` and ``np.tanh`` with
    their output buffers): ``values`` only runs them. ``dot`` rather than ``matmul``: about 1 us
    less per call for these shapes."""

    def __init__(self, policy: StudentPolicy, shape: tuple[int, ...]) -> None:
        sd = policy.state_dict()
        n_in = policy.obs_dim
        hid = sd["f_s.0.weight"].shape[0]
        n_out = policy.n_actions + 1  # logits and value
        head_w = np.concatenate([_f64(sd, "pi.weight"), _f64(sd, "v.weight")]).T  # [H, A + 1]
        head_b = np.concatenate([_f64(sd, "pi.bias"), _f64(sd, "v.bias")])
        # input [x | 1]; the observation buffer is a view of x
        xa = np.zeros((1, n_in + 1), dtype=np.float32)
        xa[0, n_in] = 1.0
        self.input = xa[:, :n_in].reshape(1, *shape)
        assert np.shares_memory(self.input, xa)
        self.fused = policy.f_t is not None
        if not self.fused:
            # [x | 1] -> [h1 | check | 1] -> [h2 | 1] -> logits, value
            w1 = _stack(
                np.hstack([_f64(sd, "f_s.0.weight").T, np.zeros((n_in, 1))]),
                np.append(_f64(sd, "f_s.0.bias"), 0.0),
            )
            h1a = np.ones((1, hid + 2), dtype=np.float32)
            h1 = h1a[:, : hid + 1]
            w2 = _stack(_f64(sd, "f_s.2.weight").T, np.zeros(hid), _f64(sd, "f_s.2.bias"))
            h2a = np.ones((1, hid + 1), dtype=np.float32)
            h2 = h2a[:, :hid]
            out = np.zeros((1, n_out), dtype=np.float32)
            self.steps = self._bind(
                (xa, w1, h1), h1, (h1a, w2, h2), h2, (h2a, _stack(head_w, head_b), out)
            )
            self.out = out[0].tolist
            return
        assert policy.attention is not None
        heads, d = policy.attention.heads, policy.attention.d
        # [x | 1] -> [1 | h1_T | h1_S | check | 1]: f_S and f_T read the same input, one product
        w1 = _stack(
            np.hstack(
                [_f64(sd, "f_t.0.weight").T, _f64(sd, "f_s.0.weight").T, np.zeros((n_in, 1))]
            ),
            np.concatenate([_f64(sd, "f_t.0.bias"), _f64(sd, "f_s.0.bias"), [0.0]]),
        )
        h1a = np.ones((1, 2 * hid + 3), dtype=np.float32)
        h1 = h1a[:, 1 : 2 * hid + 2]
        # -> the two tokens [h_S | h_T]: [h1_S | check | 1] @ [W; 0; b] and [1 | h1_T] @ [b; W]
        # (two products read half the weights of one block-diagonal product; the check row
        # spreads a NaN to h_S, hence to every output)
        hst = np.zeros((1, 2 * hid), dtype=np.float32)
        w2_s = _stack(_f64(sd, "f_s.2.weight").T, np.zeros(hid), _f64(sd, "f_s.2.bias"))
        w2_t = _stack(_f64(sd, "f_t.2.bias"), _f64(sd, "f_t.2.weight").T)
        tokens = hst.reshape(2, hid)  # rows h_S, h_T
        wq = _f64(sd, "attention.w_q.weight").T.reshape(hid, heads, d)
        wk = _f64(sd, "attention.w_k.weight").T.reshape(hid, heads, d)
        wv = _f64(sd, "attention.w_v.weight").T.reshape(hid, heads, d)
        wo = _f64(sd, "attention.w_o.weight").T  # [heads * d, H]
        a = [wq[:, h, :] @ wk[:, h, :].T / math.sqrt(d) for h in range(heads)]
        c = [wv[:, h, :] @ wo[h * d : (h + 1) * d, :] @ head_w for h in range(heads)]
        # tokens @ [A_1 .. A_heads | C_1 .. C_heads | W_head]: row 0 (h_S) gives u_h = h_S A_h,
        # h_S C_h and h_S W_head; row 1 (h_T) gives h_T C_h (and unused columns).
        wz = _stack(np.hstack([*a, *c, head_w]))
        z = np.zeros((2, wz.shape[1]), dtype=np.float32)
        u_t = z[0, : heads * hid].reshape(heads, hid).T  # [H, heads]
        scores = np.zeros((2, heads), dtype=np.float32)  # [token, head]
        self.steps = self._bind(
            (xa, w1, h1),
            h1,
            (h1a[:, hid + 1 :], w2_s, hst[:, :hid]),
            (h1a[:, : hid + 1], w2_t, hst[:, hid:]),
            hst,
            (tokens, wz, z),
            (tokens, u_t, scores),
        )
        self.scores = scores.tolist
        self.tail = z[:, heads * hid :].tolist  # [2, heads * (A + 1) + A + 1]
        self.heads, self.n_out = heads, n_out
        self.const = (_f64(sd, "attention.w_o.bias") @ head_w + head_b).tolist()

    @staticmethod
    def _bind(*steps: tuple[np.ndarray, np.ndarray, np.ndarray] | np.ndarray) -> tuple[Any, ...]:
        """(a, w, out): ``a.dot(w, out)``; an array: tanh in place."""
        bound = []
        for step in steps:
            if isinstance(step, tuple):
                a, w, out = step
                # dot writes only into a C-contiguous array of its result type
                assert out.flags.c_contiguous and out.dtype == np.float32 == a.dtype == w.dtype
                bound.append(partial(a.dot, w, out))
            else:
                bound.append(partial(np.tanh, step, step))
        return tuple(bound)

    def values(self) -> list[float]:
        for step in self.steps:
            step()
        if not self.fused:
            values: list[float] = self.out()
            return values
        (s_s, s_t), (y_s, y_t) = self.scores(), self.tail()
        n_out = self.n_out
        base = self.heads * n_out
        out = [self.const[j] + y_s[base + j] for j in range(n_out)]
        for h in range(self.heads):
            # softmax over the two tokens: the weight on h_S
            diff = s_t[h] - s_s[h]
            if diff > 0.0:
                e = math.exp(-diff)
                w_s = e / (1.0 + e)
            else:
                w_s = 1.0 / (1.0 + math.exp(diff))
            w_t = 1.0 - w_s
            k = h * n_out
            for j in range(n_out):
                out[j] += w_s * y_s[k + j] + w_t * y_t[k + j]
        return out


class NumpyEngine:
    """The policy as numpy products. Same maths as ``StudentPolicy.forward`` (networks.py)."""

    name = "numpy"

    def __init__(self, policy: StudentPolicy, shape: tuple[int, ...]) -> None:
        sd = policy.state_dict()
        self.n_actions = policy.n_actions
        self.fused = policy.f_t is not None
        self.hidden = sd["f_s.0.weight"].shape[0]
        self._program = _Program(policy, shape)
        # batches: the layers as written, float32 weights [in, out]
        self.w1, self.b1 = _w(sd, "f_s.0.weight").T.copy(), _w(sd, "f_s.0.bias")
        self.w2_s, self.b2_s = _w(sd, "f_s.2.weight").T.copy(), _w(sd, "f_s.2.bias")
        if self.fused:
            assert policy.attention is not None
            self.heads, self.d = policy.attention.heads, policy.attention.d
            # f_S and f_T read the same input: one product for both first layers.
            self.w1 = np.concatenate([_w(sd, "f_s.0.weight"), _w(sd, "f_t.0.weight")]).T.copy()
            self.b1 = np.concatenate([_w(sd, "f_s.0.bias"), _w(sd, "f_t.0.bias")])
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
        # policy and value heads in one product: [H, A + 1]
        self.w_head = np.concatenate([_w(sd, "pi.weight"), _w(sd, "v.weight")]).T.copy()
        self.b_head = np.concatenate([_w(sd, "pi.bias"), _w(sd, "v.bias")])
        # A separate critic (``critic: separate``): V(s) from its own MLP f_V, computed beside
        # the program, whose value column (the v head on h) is then replaced.
        self.critic: tuple[np.ndarray, ...] | None = None
        if policy.f_v is not None:
            self.critic = (
                _w(sd, "f_v.0.weight").T.copy(),
                _w(sd, "f_v.0.bias"),
                _w(sd, "f_v.2.weight").T.copy(),
                _w(sd, "f_v.2.bias"),
                _w(sd, "v.weight")[0].copy(),
                _w(sd, "v.bias"),
            )
        # The NaN spread needs IEEE products in the BLAS (0 * inf = NaN, no skipped zeros):
        # checked once; a BLAS that fails it gets an explicit check of the input instead.
        self.checks_input = not self._spreads_nan()

    def _value(self, x: np.ndarray) -> np.ndarray:
        """V(s) of rows ``x`` [B, n_in] through the separate critic."""
        assert self.critic is not None
        w1, b1, w2, b2, wv, bv = self.critic
        h = np.tanh(x @ w1 + b1)
        h = np.tanh(h @ w2 + b2)
        value: np.ndarray = h @ wv + bv
        return value

    def _spreads_nan(self) -> bool:
        buf = self._program.input
        with np.errstate(all="ignore"):
            buf.fill(0.0)
            buf.flat[0] = np.inf
            out = self._program.values()
        buf.fill(0.0)
        return not any(math.isfinite(v) for v in out)

    @property
    def input(self) -> np.ndarray:
        return self._program.input

    def values(self) -> list[float]:
        if self.checks_input and not np.isfinite(self._program.input).all():
            return [math.nan] * (self.n_actions + 1)
        out = self._program.values()
        if self.critic is not None and not math.isnan(out[-1]):  # NaN: a non-finite input
            out[-1] = float(self._value(self._program.input.reshape(1, -1))[0])
        return out

    def one(self) -> Forward:
        out = np.asarray([self.values()], dtype=np.float32)
        return Forward(out[:, : self.n_actions], out[:, self.n_actions])

    def _trunk(self, x: np.ndarray) -> np.ndarray:
        h1 = x @ self.w1
        h1 += self.b1
        np.tanh(h1, out=h1)
        hid = self.hidden
        h_s = h1[:, :hid] @ self.w2_s
        h_s += self.b2_s
        np.tanh(h_s, out=h_s)
        if not self.fused:
            return h_s
        h_t = h1[:, hid:] @ self.w2_t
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

    def batch(self, obs: np.ndarray) -> Forward:
        x = np.ascontiguousarray(obs, dtype=np.float32).reshape(obs.shape[0], -1)
        out = self._trunk(x) @ self.w_head
        out += self.b_head
        value = out[:, self.n_actions] if self.critic is None else self._value(x)
        return Forward(out[:, : self.n_actions], value)
