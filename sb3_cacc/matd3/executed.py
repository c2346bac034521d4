"""The executed command as a differentiable function of the policy's action (docs/spec.md §8).

The critic of the executed command (``MATD3(critic_action="executed")``) values the command
that enters the delay queue, ``u*``, not the proposal ``(α, β, û)``; the actor's gradient must
then flow through the OVM filter. :class:`ExecutedCommand` is the filter in torch, the same
arithmetic as :func:`sb3_cacc.envs.core.ovm_filter` (tested equal to it): in the OVM branch
``u* = clip(u'(α, β))`` depends on ``α, β``, in the policy branch ``u* = û``; the branch
choice itself is a comparison and carries no gradient. Without the filter the action is the
command, ``u* = clip(a)``.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th

from ..envs.config import PlatoonConfig


class ExecutedCommand:
    """``u*(a, s) / u_max`` from actions scaled to ``[-1, 1]`` and the filter's state ``s = (h, v, v_lead)``.

    :param config: the env's :class:`~sb3_cacc.envs.config.PlatoonConfig` (preset, filter, gain ranges)
    """

    def __init__(self, config: PlatoonConfig) -> None:
        p = config.preset
        if getattr(config, "gain_action", False) or getattr(config, "predictive_gain_action", False):
            raise ValueError("critic_action='executed' values the filter's or the bare command; with a gain action "
                             "(gain_action, predictive_gain_action) use critic_action='proposal'")
        self.preset, self.ovm_filter = p, bool(config.ovm_filter)
        if self.ovm_filter:
            low = [config.alpha_range[0], config.beta_range[0], p.u_min]
            high = [config.alpha_range[1], config.beta_range[1], p.u_max]
        else:
            low, high = [p.u_min], [p.u_max]
        self.low, self.high = np.array(low, dtype=np.float64), np.array(high, dtype=np.float64)
        self._tensors: dict[tuple[th.dtype, th.device], tuple[th.Tensor, th.Tensor]] = {}
        self.prepare(th.device("cpu"))

    def prepare(self, device: th.device | str, dtype: th.dtype = th.float32) -> None:
        """Make the bounds' tensors for ``device`` now: made on first use inside a compiled update,
        they would change the dict that the compiled code's guards read, and the next call would
        compile the update again."""
        self._bounds(th.empty(0, dtype=dtype, device=device))

    @property
    def needs_state(self) -> bool:
        """Whether :meth:`__call__` reads the filter's state."""
        return self.ovm_filter

    def _bounds(self, like: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``(low, high)`` as tensors of ``like``'s dtype and device (made once per kind)."""
        key = (like.dtype, like.device)
        if key not in self._tensors:
            self._tensors[key] = (th.as_tensor(self.low, dtype=like.dtype, device=like.device),
                                  th.as_tensor(self.high, dtype=like.dtype, device=like.device))
        return self._tensors[key]

    def _unscale(self, scaled: th.Tensor) -> th.Tensor:
        """SB3's ``unscale_action``: ``[-1, 1]`` → ``[low, high]``, then the env's clip."""
        low, high = self._bounds(scaled)
        return th.minimum(th.maximum(low + 0.5 * (scaled + 1.0) * (high - low), low), high)

    def _reward(self, h: th.Tensor, v: th.Tensor, v_lead: th.Tensor, command: th.Tensor) -> th.Tensor:
        """:func:`~sb3_cacc.envs.core.one_step_reward`: the own reward of ``command`` now, ``v_lead`` held."""
        p = self.preset
        v_next = (v + command.clamp(p.u_min, p.u_max) * p.dt).clamp(0.0, p.v_max)
        u = (v_next - v) / p.dt
        h_next = h + 0.5 * p.dt * (2.0 * v_lead - v - v_next)
        return (p.w1 * (h_next - p.h_star) ** 2 + p.w2 * (v_next - p.v_star) ** 2 + p.w3 * u**2) / p.reward_divisor

    def branch(self, scaled: th.Tensor, state: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``(u*, use_ovm)`` in m/s² for actions ``(..., 3)`` and states ``(..., 3)``."""
        p = self.preset
        a = self._unscale(scaled)
        h, v, v_lead = state[..., 0], state[..., 1], state[..., 2]
        hc = h.clamp(p.h_s, p.h_g)  # core.ovm_velocity
        v_opt = 0.5 * p.v_max * (1.0 - th.cos(math.pi * (hc - p.h_s) / (p.h_g - p.h_s)))
        u_ovm = a[..., 0] * (v_opt - v) + a[..., 1] * (v_lead - v)
        u_hat = a[..., 2]
        use_ovm = self._reward(h, v, v_lead, u_ovm) >= self._reward(h, v, v_lead, u_hat)
        return th.where(use_ovm, u_ovm.clamp(p.u_min, p.u_max), u_hat), use_ovm

    def __call__(self, scaled: th.Tensor, state: th.Tensor | None = None) -> th.Tensor:
        """The executed command ``u* / u_max``, shape ``(..., 1)``."""
        if not self.ovm_filter:
            return self._unscale(scaled) / self.preset.u_max
        if state is None:
            raise ValueError("the OVM filter's command depends on the state (h, v, v_lead): pass state=")
        u_star, _ = self.branch(scaled, state.to(scaled.dtype))
        return (u_star / self.preset.u_max)[..., None]


__all__ = ["ExecutedCommand"]
