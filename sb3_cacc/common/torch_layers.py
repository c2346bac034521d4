"""The DAMARL attention features extractor (docs/spec.md §9).

Ground floor: this module imports nothing else of ``sb3_cacc``. It reads the token layout from
the observation space's ``n_tokens`` / ``token_dim`` / ``presence_index`` attributes (what
:class:`sb3_cacc.envs.spaces.TokenBox` carries), or from keyword arguments when a copy of the
space has lost them (e.g. a plain ``Box`` after a wrapper).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import gymnasium as gym
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from torch import nn

DEFAULT_PRESENCE_INDEX = 5
"""Column of the presence flag when the space does not say (five features first, docs/spec.md §6)."""


def read_token_layout(space: gym.spaces.Box, n_tokens: int | None = None,
                      presence_index: int | None = None) -> tuple[int, int, int]:
    """``(n_tokens, token_dim, presence_index)`` of a flat token observation space.

    The space's own attributes win; ``n_tokens`` / ``presence_index`` are the fallback for a
    plain ``Box``. Raises ``ValueError`` when the layout cannot be known or does not fit.
    """
    if len(space.shape) != 1:
        raise ValueError(f"token observations must be flat vectors, got shape {space.shape}")
    dim = int(space.shape[0])
    n_tokens = getattr(space, "n_tokens", n_tokens)
    presence_index = getattr(space, "presence_index", presence_index)
    if n_tokens is None:
        raise ValueError(f"cannot tell the token layout of {space!r}: use an sb3_cacc env (TokenBox) or pass "
                         f"features_extractor_kwargs=dict(n_tokens=...)")
    n_tokens = int(n_tokens)
    if n_tokens < 1 or dim % n_tokens:
        raise ValueError(f"an observation of {dim} values does not split into n_tokens={n_tokens} equal tokens")
    token_dim = dim // n_tokens
    presence_index = DEFAULT_PRESENCE_INDEX if presence_index is None else int(presence_index)
    if not 0 <= presence_index < token_dim:
        raise ValueError(f"presence_index={presence_index} is outside a token of width {token_dim}")
    return n_tokens, token_dim, presence_index


def read_pending_layout(space: gym.spaces.Box, token_dim: int,
                        pending_layout: Sequence[int] | None = None) -> tuple[int, int, int] | None:
    """``(pending_index, pending_mask_index, n_pending)`` of the padded delay layout (issue 14), or
    ``None`` when the tokens have no masked pending block.

    The space's ``pending_index`` / ``pending_mask_index`` / ``n_pending`` attributes (a TokenBox's)
    win; ``pending_layout`` is the fallback for a plain ``Box``.
    """
    n = getattr(space, "n_pending", None)
    layout: tuple[int, ...] | None
    if n is not None:
        token_space: Any = space  # a TokenBox: the pending layout is its attributes
        layout = (token_space.pending_index, token_space.pending_mask_index, n) if n else None
    else:
        layout = None if pending_layout is None else tuple(int(x) for x in pending_layout)
    if layout is None:
        return None
    start, mask_start, n = layout
    if n < 1 or start < 0 or mask_start < 0 or max(start, mask_start) + n > token_dim \
            or abs(start - mask_start) < n:
        raise ValueError(f"pending layout {layout} (pending_index, pending_mask_index, n_pending) does not fit a "
                         f"token of width {token_dim} as two disjoint blocks")
    return start, mask_start, n


class AttentionExtractor(BaseFeaturesExtractor):
    """Ego-query multi-head attention over an agent's tokens (docs/spec.md §9, DAMARL's actor).

    1. every token goes through the same MLP encoder (``encoder_arch``, default 64×64);
    2. the ego token's encoding queries all tokens (ego included) with ``n_heads`` heads of total
       width ``attention_dim``; absent neighbours (presence flag 0) are masked out, so their
       content cannot change the output;
    3. an MLP decoder (``decoder_arch``) maps ``[ego encoding, attention output]`` to the features.

    Works on any leading batch shape ``(..., n_tokens * token_dim)``.

    :param observation_space: flat token space (``TokenBox``) or a ``Box`` plus ``n_tokens``
    :param encoder_arch: hidden sizes of the per-token encoder
    :param attention_dim: width of queries/keys/values over all heads
    :param n_heads: attention heads (must divide ``attention_dim``)
    :param decoder_arch: hidden sizes of the decoder; its last size is ``features_dim``
    :param activation_fn: activation of the encoder and decoder
    :param n_tokens: token count when the space does not carry it
    :param presence_index: presence column when the space does not carry it
    :param pending_layout: ``(pending_index, pending_mask_index, n_pending)`` when the space does
        not carry it: pending entries whose mask is 0 are zeroed before the encoder (issue 14)
    """

    def __init__(self, observation_space: gym.spaces.Box, encoder_arch: Sequence[int] = (64, 64),
                 attention_dim: int = 128, n_heads: int = 2, decoder_arch: Sequence[int] = (128,),
                 activation_fn: type[nn.Module] = nn.ReLU, n_tokens: int | None = None,
                 presence_index: int | None = None, pending_layout: Sequence[int] | None = None) -> None:
        layout = read_token_layout(observation_space, n_tokens, presence_index)
        pending = read_pending_layout(observation_space, layout[1], pending_layout)
        encoder_arch, decoder_arch = list(encoder_arch), list(decoder_arch)
        if not encoder_arch:
            raise ValueError("encoder_arch needs at least one layer")
        if attention_dim % n_heads:
            raise ValueError(f"attention_dim={attention_dim} is not divisible by n_heads={n_heads}")
        enc_dim = encoder_arch[-1]
        features_dim = decoder_arch[-1] if decoder_arch else enc_dim + attention_dim
        super().__init__(observation_space, features_dim)
        self.n_tokens, self.token_dim, self.presence_index = layout
        self.n_heads, self.head_dim = n_heads, attention_dim // n_heads
        self.pending_layout = pending
        self.encoder = nn.Sequential(*create_mlp(self.token_dim, -1, encoder_arch, activation_fn))
        self.query = nn.Linear(enc_dim, attention_dim)
        self.key_value = nn.Linear(enc_dim, 2 * attention_dim)
        self.out = nn.Linear(attention_dim, attention_dim)
        self.decoder = nn.Sequential(*create_mlp(enc_dim + attention_dim, -1, decoder_arch, activation_fn))

    def _pool(self, observations: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``(ego encoding (B, E), attention-pooled encodings (B, H, E), weights (B, H, T))``.

        Standard scaled dot-product attention, computed without projecting every token: with
        ``q_h`` the ego query of head ``h`` and ``K_h``, ``V_h``, ``c_h`` the head's key/value
        weights and value bias,

        * ``q_h · (K_h e_t + b_k,h) = (K_h^T q_h) · e_t + const``, and a per-query constant does
          not change a softmax, so the scores are ``(K_h^T W_q,h) e_0 · e_t / sqrt(d)`` (plus a
          term in the query bias): one ``E × E`` matrix per head, folded from the weights;
        * the weights sum to 1, so ``sum_t w_ht (V_h e_t + c_h) = V_h p_h + c_h`` with the pooled
          encoding ``p_h = sum_t w_ht e_t``; the value projection is applied by the caller.

        Same function (and gradients) as projecting queries, keys and values per token, fewer flops.
        """
        tokens = observations.reshape(-1, self.n_tokens, self.token_dim)
        absent = ~(tokens[..., self.presence_index] > 0.5)
        absent[:, 0] = False  # the ego token is always there
        # Absent neighbours get zero weight, and their content is zeroed before the encoder, so
        # nothing of it (not even a NaN) gets through.
        drop = absent[..., None]
        if self.pending_layout is not None:  # and masked pending entries: zero, whatever they hold
            start, mask_start, n = self.pending_layout
            invalid = ~(tokens[..., mask_start : mask_start + n] > 0.5)  # (B, T, K)
            drop = drop.expand(-1, -1, self.token_dim).clone()
            drop[..., start : start + n] |= invalid
        tokens = tokens.masked_fill(drop, 0.0)
        enc = self.encoder(tokens)  # (B, T, E), one shared MLP per token
        b, h, d = enc.shape[0], self.n_heads, self.head_dim
        ego = enc[:, 0]
        w_k = self.key_value.weight[: h * d].reshape(h, d, -1)  # (H, d, E)
        w_q, b_q = self.query.weight.reshape(h, d, -1), self.query.bias.reshape(h, d)
        scale = 1.0 / math.sqrt(d)
        # (H*E, E) and (H*E,): ego encoding -> each head's query in encoding space, K_h^T q_h / sqrt(d)
        q_weight = th.einsum("hdf,hde->hef", w_q, w_k).reshape(-1, w_q.shape[-1]) * scale
        q_bias = th.einsum("hd,hde->he", b_q, w_k).reshape(-1) * scale
        q_k = nn.functional.linear(ego, q_weight, q_bias).reshape(b, h, -1)  # (B, H, E)
        # Broadcast products over the handful of tokens (not bmm/einsum: several times faster on
        # CPU); tokens on dim 1, where a softmax over 2-3 entries is much faster than on the last.
        scores = (enc[:, :, None] * q_k[:, None]).sum(-1)  # (B, T, H)
        weights = th.softmax(scores.masked_fill(absent[:, :, None], float("-inf")), dim=1)  # (B, T, H)
        pooled = (weights[..., None] * enc[:, :, None]).sum(1)  # (B, H, E): attention-weighted encodings
        return ego, pooled, weights.transpose(1, 2)

    def _value_out(self) -> tuple[th.Tensor, th.Tensor]:
        """``(W, b)`` of the map from the pooled encodings ``(B, H*E)`` to the attention output:
        the value projection of each head, then ``out``, folded into one ``(D, H*E)`` matrix."""
        h, d = self.n_heads, self.head_dim
        w_v = self.key_value.weight[h * d :].reshape(h, d, -1)  # (H, d, E)
        b_v = self.key_value.bias[h * d :]
        w_out = self.out.weight.reshape(-1, h, d)  # (D, H, d)
        weight = th.einsum("ohd,hde->ohe", w_out, w_v).reshape(w_out.shape[0], -1)
        return weight, self.out(b_v)

    def _attend(self, observations: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``(ego encoding (B, E), attention output (B, D), weights (B, heads, tokens))``."""
        ego, pooled, weights = self._pool(observations)
        weight, bias = self._value_out()
        return ego, nn.functional.linear(pooled.flatten(1), weight, bias), weights

    def forward(self, observations: th.Tensor) -> th.Tensor:
        lead = observations.shape[:-1]
        ego, pooled, _ = self._pool(observations)
        weight, bias = self._value_out()
        first = self.decoder[0] if len(self.decoder) else None
        if isinstance(first, nn.Linear):
            # The decoder's first layer is linear in [ego, attention output] and the attention
            # output is linear in the pooled encodings: fold the two maps (per call, a few small
            # matmuls) so that each row costs one (E + H*E) x F product instead of three layers.
            w_ego, w_att = first.weight.split([ego.shape[-1], weight.shape[0]], dim=1)
            folded = th.cat([w_ego, w_att @ weight], dim=1)
            hidden = nn.functional.linear(th.cat([ego, pooled.flatten(1)], dim=-1), folded, first.bias + w_att @ bias)
            features = self.decoder[1:](hidden)
        else:
            features = th.cat([ego, nn.functional.linear(pooled.flatten(1), weight, bias)], dim=-1)
        return features.reshape(*lead, self.features_dim)

    def attention_weights(self, observations: th.Tensor) -> th.Tensor:
        """Attention weights ``(..., n_heads, n_tokens)``; each head's weights sum to 1 over present tokens."""
        lead = observations.shape[:-1]
        return self._attend(observations)[2].reshape(*lead, self.n_heads, self.n_tokens)


__all__ = ["AttentionExtractor", "read_token_layout", "read_pending_layout", "DEFAULT_PRESENCE_INDEX"]
