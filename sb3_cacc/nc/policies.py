"""The recurrent networks of the networked A2C family (Chu et al., ICLR 2020, Sec. 4 and Fig. 2).

Every agent ``i`` of a platoon runs, at every step,

    e_i  = relu(W_x o_i)                                   (its observation: own + neighbour tokens)
    p_i  = relu(W_p [π_j^{t-1}]_{j ∈ N(i)})                (fingerprints: the neighbours' last policies)
    m_i  = relu(W_m [e_j, h_j^{t-1}]_{j ∈ N(i)})           (NeurComm only: the neighbours' messages)
    h_i, c_i = LSTM([e_i, p_i, m_i], h_i^{t-1}, c_i^{t-1})
    π_i  = head_π(h_i),   V_i = head_v(h_i)

``N(i)`` are the vehicles within ``comm_range`` (predecessors then followers, the token order of
:func:`sb3_cacc.envs.core.neighbour_offsets`); neighbours beyond the platoon's ends are zeros.
A message is the sender's encoded state and its hidden state of the previous step, so in one
step information travels one hop, and the gradient flows through the messages (differentiable
communication, BPTT over the rollout).

Parameters: every layer is an :class:`AgentLinear` whose weight has a leading group axis of size
1 (one network shared by every agent, the fast default for IA2C and NeurComm) or ``N`` (one per
agent, which ConseNet's consensus step needs). All agents of all platoons go through one batched
matrix product per layer (``bmm`` over the agent axis), so there is no Python loop over agents;
this is ``sb3_cacc.matd3.policies.AgentStack``'s idea with plain stacked linear maps, which
need no ``torch.func.vmap``.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F


class AgentLinear(nn.Module):
    """``y[b, i] = x[b, i] W_g(i) + b_g(i)`` with ``groups`` = 1 (shared) or ``N`` (per agent).

    ``weight`` is ``(groups, d_in, d_out)``, initialised like ``nn.Linear`` (each group on its own).
    """

    def __init__(self, groups: int, d_in: int, d_out: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(d_in) if d_in else 0.0
        self.weight = nn.Parameter(th.empty(groups, d_in, d_out).uniform_(-bound, bound))
        self.bias = nn.Parameter(th.empty(groups, d_out).uniform_(-bound, bound))

    def forward(self, x: th.Tensor) -> th.Tensor:  # x: (B, N, d_in)
        if self.weight.shape[0] == 1:
            return x @ self.weight[0] + self.bias[0]
        if x.shape[1] != self.weight.shape[0]:
            raise ValueError(f"per-agent layer for {self.weight.shape[0]} agents got {x.shape[1]}")
        return th.bmm(x.transpose(0, 1), self.weight).transpose(0, 1) + self.bias


def neighbours(x: th.Tensor, offsets: tuple[int, ...]) -> th.Tensor:
    """``(B, N, F)`` → ``(B, N, K, F)``: row ``i`` holds ``x[:, i + k]`` for each offset ``k``, zero
    where ``i + k`` is outside the platoon."""
    if not offsets:
        return x.new_zeros(x.shape[:2] + (0, x.shape[-1]))
    n, r = x.shape[1], max(abs(k) for k in offsets)
    padded = F.pad(x, (0, 0, r, r))
    return th.stack([padded[:, r + k: r + k + n] for k in offsets], dim=2)


def neighbour_mask(n_agents: int, offsets: tuple[int, ...]) -> np.ndarray:
    """``(N, N)`` boolean: ``mask[i, j]`` if ``j`` is one of ``i``'s neighbours (not ``i`` itself)."""
    mask = np.zeros((n_agents, n_agents), dtype=bool)
    for i in range(n_agents):
        for k in offsets:
            if 0 <= i + k < n_agents and k != 0:
                mask[i, i + k] = True
    return mask


class NCPolicy(nn.Module):
    """The networks of one learner (see the module docstring for the equations).

    :param n_groups: 1 (shared parameters) or the number of agents (per-agent parameters)
    :param obs_dim: per-agent observation size
    :param n_outputs: logits (discrete) or action dimension (continuous, Gaussian mean)
    :param fingerprint_dim: size of one agent's fingerprint (its policy: probabilities, or mean and log std)
    :param offsets: neighbour offsets (``core.neighbour_offsets(comm_range)[1:]``)
    :param communication: NeurComm's messages
    :param fingerprints: feed the neighbours' last policies
    :param continuous: Gaussian policy with a state-independent log std per group
    """

    def __init__(self, n_groups: int, obs_dim: int, n_outputs: int, fingerprint_dim: int, offsets: tuple[int, ...],
                 n_fc: int = 64, n_lstm: int = 64, communication: bool = False, fingerprints: bool = True,
                 continuous: bool = False, log_std_init: float = -0.5) -> None:
        super().__init__()
        self.offsets, self.n_lstm, self.n_fc = tuple(int(k) for k in offsets), n_lstm, n_fc
        self.communication, self.fingerprints, self.continuous = communication, fingerprints, continuous
        self.fingerprint_dim = fingerprint_dim
        k = len(self.offsets)
        self.enc_obs = AgentLinear(n_groups, obs_dim, n_fc)
        width = n_fc
        if fingerprints:
            self.enc_fp = AgentLinear(n_groups, k * fingerprint_dim, n_fc)
            width += n_fc
        if communication:
            self.enc_msg = AgentLinear(n_groups, k * (n_fc + n_lstm), n_fc)
            width += n_fc
        self.lstm = AgentLinear(n_groups, width + n_lstm, 4 * n_lstm)
        self.pi = AgentLinear(n_groups, n_lstm, n_outputs)
        self.v = AgentLinear(n_groups, n_lstm, 1)
        with th.no_grad():  # small initial policy outputs (near-uniform / near-zero mean), as SB3's A2C
            self.pi.weight.mul_(0.01)
            self.pi.bias.zero_()
        if continuous:
            self.log_std = nn.Parameter(th.full((n_groups, n_outputs), float(log_std_init)))

    @property
    def n_groups(self) -> int:
        return self.enc_obs.weight.shape[0]

    def initial_state(self, batch: int, n_agents: int) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Zero ``(h, c, fingerprint)`` for ``batch`` platoons of ``n_agents``."""
        w = self.enc_obs.weight
        return (w.new_zeros(batch, n_agents, self.n_lstm), w.new_zeros(batch, n_agents, self.n_lstm),
                w.new_zeros(batch, n_agents, self.fingerprint_dim))

    def step(self, obs: th.Tensor, h: th.Tensor, c: th.Tensor, fp: th.Tensor, start: th.Tensor | None = None):
        """One step of every agent: ``obs (B, N, D)``, state ``(B, N, H)`` twice, fingerprints
        ``(B, N, F)`` of the previous step, ``start (B,)`` true where a platoon's episode begins
        (its state and fingerprints are zeroed first). Returns ``(out, value, h, c)``."""
        if start is not None:
            keep = (~start).to(h.dtype)[:, None, None]
            h, c, fp = h * keep, c * keep, fp * keep
        e = F.relu(self.enc_obs(obs))
        parts = [e]
        if self.fingerprints:
            parts.append(F.relu(self.enc_fp(neighbours(fp, self.offsets).flatten(2))))
        if self.communication:  # messages of the previous step's hidden state and this step's encoding
            parts.append(F.relu(self.enc_msg(neighbours(th.cat([e, h], -1), self.offsets).flatten(2))))
        gates = self.lstm(th.cat(parts + [h], -1))
        i, f, g, o = gates.chunk(4, dim=-1)
        c = th.sigmoid(f) * c + th.sigmoid(i) * th.tanh(g)
        h = th.sigmoid(o) * th.tanh(c)
        return self.pi(h), self.v(h).squeeze(-1), h, c

    def distribution(self, out: th.Tensor) -> th.distributions.Distribution:
        if self.continuous:
            log_std = self.log_std if self.n_groups == 1 or out.shape[1] == self.n_groups else self.log_std[:1]
            return th.distributions.Normal(out, log_std.expand_as(out).exp())
        return th.distributions.Categorical(logits=out)

    def fingerprint(self, out: th.Tensor) -> th.Tensor:
        """What an agent tells its neighbours of its policy: probabilities, or clamped mean and log std."""
        if self.continuous:
            log_std = cast(th.distributions.Normal, self.distribution(out)).scale.log()
            return th.cat([out.clamp(-2.0, 2.0), log_std], -1)
        return th.softmax(out, -1)

    def consensus_parameters(self) -> list[nn.Parameter]:
        """The critic's parameters ConseNet averages: the LSTM and the value head (Chu et al.'s
        code averages the LSTM, which actor and critic share; the value head is the critic's own)."""
        return [self.lstm.weight, self.lstm.bias, self.v.weight, self.v.bias]


def spatial_weights(n_agents: int, alpha: float) -> np.ndarray:
    """``W[i, j] = α^|i-j|`` (Chu et al. eq. 6 on a chain); ``α = 0`` gives the identity (own reward)."""
    d = np.abs(np.arange(n_agents)[:, None] - np.arange(n_agents)[None, :])
    return np.where(d == 0, 1.0, float(alpha) ** d) if alpha > 0 else np.eye(n_agents)


def consensus_matrix(n_agents: int, offsets: tuple[int, ...]) -> np.ndarray:
    """Row-stochastic ``M``: ``M[i, j] = 1 / (1 + |N(i)|)`` for ``j ∈ {i} ∪ N(i)`` (the consensus average)."""
    m = neighbour_mask(n_agents, offsets) | np.eye(n_agents, dtype=bool)
    return m / m.sum(axis=1, keepdims=True)


def consensus_update(params: list[nn.Parameter], matrix: th.Tensor) -> None:
    """``θ_i ← Σ_j M[i, j] θ_j`` for every stacked parameter (leading agent axis), all agents at once."""
    with th.no_grad():
        for p in params:
            p.copy_(th.einsum("ij,j...->i...", matrix.to(p.dtype), p))


def nstep_returns(rewards: th.Tensor, dones: th.Tensor, last_value: th.Tensor, gamma: float) -> th.Tensor:
    """``R_t = r_t + γ (1 - d_t) R_{t+1}``, ``R_T = V(s_T)``: rewards ``(T, B, N)``, dones ``(T, B)``
    (the step ended the platoon's episode), last_value ``(B, N)``. Returns ``(T, B, N)``."""
    out = th.empty_like(rewards)
    ret = last_value
    for t in range(rewards.shape[0] - 1, -1, -1):
        ret = rewards[t] + gamma * (1.0 - dones[t].to(rewards.dtype))[:, None] * ret
        out[t] = ret
    return out


__all__ = ["AgentLinear", "NCPolicy", "neighbours", "neighbour_mask", "spatial_weights", "consensus_matrix",
           "consensus_update", "nstep_returns"]
