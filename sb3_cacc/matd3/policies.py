"""Networks of multi-agent TD3: decentralized actors, centralized twin critics (docs/spec.md §9).

Shapes: the learner works on whole platoons, ``obs (B, N, D)``, ``actions (B, N, A)``. With
``share_parameters=True`` (the default, the paper's "shared policy") one actor acts for every
agent and each critic is one network with ``N`` outputs ``Q_1..Q_N``; with
``share_parameters=False`` every agent has its own actor and critics, stored as stacked
parameters (:class:`AgentStack`) and evaluated in one batched call, not a loop over agents.
"""

from __future__ import annotations

import copy
from typing import Any, Callable, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim, get_flattened_obs_dim
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    FlattenExtractor,
    create_mlp,
    get_actor_critic_arch,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from ..common.torch_layers import AttentionExtractor


class AgentStack(nn.Module):
    """``n`` independent copies of a module, run in one batched call (``torch.func.vmap``).

    Every parameter is stored once with a leading axis of size ``n`` (so optimizers, Polyak
    updates and state dicts see ordinary tensors). ``forward(x)`` takes ``x`` of shape
    ``(n, ...)`` (one input per copy) or, with ``shared_input=True``, one input for all copies;
    it returns ``(n, ...)``.
    """

    _template: nn.Module  # in __dict__, outside the module tree (see __init__)

    def __init__(self, make: Callable[[], nn.Module], n: int) -> None:
        super().__init__()
        copies = [make() for _ in range(n)]
        params, buffers = th.func.stack_module_state(copies)
        if buffers:
            raise ValueError("AgentStack supports modules without buffers (no batch norm)")
        self.n = n
        self._names = {name: name.replace(".", "__") for name in params}
        self.params = nn.ParameterDict({key: nn.Parameter(params[name]) for name, key in self._names.items()})
        # A parameter-free template, kept out of the module tree (not in state_dict, never on a device).
        self.__dict__["_template"] = copy.deepcopy(copies[0]).to("meta")

    def forward(self, x: th.Tensor, shared_input: bool = False) -> th.Tensor:
        params = {name: self.params[key] for name, key in self._names.items()}

        def call(p: dict[str, th.Tensor], xi: th.Tensor) -> th.Tensor:
            return th.func.functional_call(self._template, p, (xi,))

        return th.func.vmap(call, in_dims=(0, None if shared_input else 0))(params, x)


class AgentActor(nn.Module):
    """One agent's deterministic actor: features extractor, then an MLP; ``forward`` returns the
    pre-activation of the ``tanh`` output (:class:`MultiAgentActor` squashes it)."""

    def __init__(self, observation_space: spaces.Box, action_dim: int, net_arch: list[int],
                 features_extractor_class: type[BaseFeaturesExtractor], features_extractor_kwargs: dict[str, Any],
                 activation_fn: type[nn.Module]) -> None:
        super().__init__()
        self.features_extractor = features_extractor_class(observation_space, **features_extractor_kwargs)
        dim = self.features_extractor.features_dim
        # No Tanh module at the end (it has no parameters, so state dicts are unchanged): the
        # pre-activation is what an anti-saturation penalty needs.
        self.mu = nn.Sequential(*create_mlp(dim, action_dim, net_arch, activation_fn, squash_output=False))

    def forward(self, obs: th.Tensor) -> th.Tensor:
        lead = obs.shape[:-1]
        features = self.features_extractor(obs.reshape(-1, obs.shape[-1]))
        return self.mu(features).reshape(*lead, -1)


class MultiAgentActor(BasePolicy):
    """Decentralized actors: agent ``i``'s action depends on its local observation ``o_i`` only.

    ``forward`` takes ``(..., N, D)`` (with shared parameters any ``(..., D)``) and returns
    actions in ``[-1, 1]``.
    """

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box, net_arch: list[int],
                 n_agents: int = 1, share_parameters: bool = True,
                 features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
                 features_extractor_kwargs: dict[str, Any] | None = None,
                 activation_fn: type[nn.Module] = nn.ReLU, normalize_images: bool = False) -> None:
        super().__init__(observation_space, action_space, features_extractor_class, features_extractor_kwargs,
                         normalize_images=normalize_images, squash_output=True)
        self.net_arch, self.activation_fn = net_arch, activation_fn
        self.n_agents, self.share_parameters = n_agents, share_parameters

        def make() -> AgentActor:
            return AgentActor(observation_space, get_action_dim(action_space), net_arch, features_extractor_class,
                              self.features_extractor_kwargs, activation_fn)

        self.net = make() if share_parameters else AgentStack(make, n_agents)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(net_arch=self.net_arch, n_agents=self.n_agents, share_parameters=self.share_parameters,
                    features_extractor_class=self.features_extractor_class,
                    features_extractor_kwargs=self.features_extractor_kwargs, activation_fn=self.activation_fn)
        return data

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return th.tanh(self.pre_tanh(obs))

    def pre_tanh(self, obs: th.Tensor) -> th.Tensor:
        """The actions before the ``tanh`` squashing (``forward`` is ``tanh`` of this)."""
        obs = obs.float()
        if self.share_parameters:
            return self.net(obs)
        if obs.dim() < 2 or obs.shape[-2] != self.n_agents:
            raise ValueError(f"per-agent actors need observations of shape (..., {self.n_agents}, obs_dim), "
                             f"got {tuple(obs.shape)}")
        return self.net(obs.movedim(-2, 0)).movedim(0, -2)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        if self.share_parameters:
            return self(observation)
        obs: th.Tensor = observation  # type: ignore[assignment]  # SB3's PyTorchObs allows dicts; this is a Box
        m = obs.shape[0]
        if m % self.n_agents:
            raise ValueError(f"per-agent actors act on whole platoons: got {m} observations, not a multiple of "
                             f"the platoon size {self.n_agents} (slot p * N + i is agent i of platoon p)")
        return self(obs.reshape(m // self.n_agents, self.n_agents, -1)).reshape(m, -1)


class CentralizedCritic(BaseModel):
    """Twin centralized critics ``Q_k,i(x, a_1..a_N)``, one value per agent (docs/spec.md §9).

    ``x`` is the concatenation of the ``N`` agents' observations. ``forward(obs, actions)``
    returns ``n_critics`` tensors of shape ``(B, N)``. ``action_dim`` is the width of each
    agent's action input (default: the action space's; 1 for a critic of the executed command).
    """

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box, net_arch: list[int],
                 n_agents: int = 1, share_parameters: bool = True, n_critics: int = 2,
                 activation_fn: type[nn.Module] = nn.ReLU, normalize_images: bool = False,
                 action_dim: int | None = None) -> None:
        super().__init__(observation_space, action_space, normalize_images=normalize_images)
        self.net_arch, self.activation_fn = net_arch, activation_fn
        self.n_agents, self.share_parameters, self.n_critics = n_agents, share_parameters, n_critics
        self.action_dim = get_action_dim(action_space) if action_dim is None else int(action_dim)
        in_dim = n_agents * (get_flattened_obs_dim(observation_space) + self.action_dim)
        out_dim = n_agents if share_parameters else 1

        def make() -> nn.Module:
            return nn.Sequential(*create_mlp(in_dim, out_dim, net_arch, activation_fn))

        self.q_networks = nn.ModuleList(
            [make() if share_parameters else AgentStack(make, n_agents) for _ in range(n_critics)]
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(net_arch=self.net_arch, n_agents=self.n_agents, share_parameters=self.share_parameters,
                    n_critics=self.n_critics, activation_fn=self.activation_fn, action_dim=self.action_dim)
        return data

    def _q(self, net: nn.Module, x: th.Tensor) -> th.Tensor:
        """``x``: ``(B, in)`` seen by every agent's critic, or ``(B, N, in)``, row ``i`` for agent ``i``."""
        if self.share_parameters:
            q = net(x)  # (B, N) or (B, N_rows, N_heads)
            return q if x.dim() == 2 else q.diagonal(dim1=-2, dim2=-1)
        if x.dim() == 2:
            return net(x, shared_input=True).squeeze(-1).transpose(0, 1)
        return net(x.movedim(1, 0)).squeeze(-1).transpose(0, 1)

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        x = th.cat([obs.float().flatten(-2), actions.flatten(-2)], dim=-1)
        return tuple(self._q(net, x) for net in self.q_networks)

    def q1_own(self, obs: th.Tensor, actions: th.Tensor, own_actions: th.Tensor) -> th.Tensor:
        """``Q_1,i(x, a_1..a_{i-1}, own_i, a_{i+1}..a_N)`` for every ``i``, shape ``(B, N)``.

        The MADDPG policy gradient (Lowe et al. 2017, eq. 5): agent i's own action from its
        current actor, the others' from the replay buffer; one batched call for all agents.

        With shared parameters (one critic network with ``N`` heads) this does not run the
        network on ``B × N`` joint inputs: the first layer is linear in the actions, so
        ``W [x, a_buf] + b`` is computed once per platoon row and agent ``i``'s row adds the
        rank-``A`` correction ``W[:, block of a_i] (own_i - a_i)``; the hidden layers run on
        ``B × N`` rows and the last layer computes only head ``i`` for row ``i``. Same values
        and gradients as :meth:`q1_own_reference` (up to float rounding).
        """
        net = self.q_networks[0]
        if self.share_parameters and isinstance(net, nn.Sequential) and isinstance(net[0], nn.Linear) \
                and isinstance(net[-1], nn.Linear):
            return self._q1_own_shared(net, obs, actions, own_actions)
        return self.q1_own_reference(obs, actions, own_actions)

    def q1_own_reference(self, obs: th.Tensor, actions: th.Tensor, own_actions: th.Tensor) -> th.Tensor:
        """:meth:`q1_own` the direct way: the critic on the ``B × N`` joint inputs (the diagonal
        of its ``(B, N, N)`` outputs with shared parameters)."""
        n = self.n_agents
        own = th.eye(n, dtype=th.bool, device=obs.device)[:, :, None]  # (N_i, N_j, 1)
        joint = th.where(own, own_actions[:, None], actions[:, None])  # (B, N_i, N_j, A)
        x = th.cat([obs.float().flatten(-2)[:, None].expand(-1, n, -1), joint.flatten(-2)], dim=-1)
        return self._q(net=self.q_networks[0], x=x)

    def _q1_own_shared(self, net: nn.Sequential, obs: th.Tensor, actions: th.Tensor,
                       own_actions: th.Tensor) -> th.Tensor:
        n, a_dim = self.n_agents, actions.shape[-1]
        first, last = cast(nn.Linear, net[0]), cast(nn.Linear, net[-1])
        x = th.cat([obs.float().flatten(-2), actions.flatten(-2)], dim=-1)  # (B, in): the buffer's joint input
        w_act = first.weight[:, -n * a_dim :].reshape(-1, n, a_dim)  # (H, N, A): the action columns, per agent
        # Row i of agent i: W [x, a_buf] + b + W_a,i (own_i - a_i); einsum is one batched matmul over agents.
        h = first(x)[:, None] + th.einsum("bna,hna->bnh", own_actions - actions, w_act)  # (B, N, H)
        if len(net) > 1:
            # The hidden layers on (B * N, H) rows: on the 3-D sum (a broadcast add's layout),
            # torch.compile's decomposition ran them as a bmm against the weight expanded B times,
            # ~3x the time of this mm.
            h = net[1:-1](h.reshape(-1, h.shape[-1])).reshape(h.shape[0], n, -1)
            # Last layer: head i only, for row i.
            return th.einsum("bnh,nh->bn", h, last.weight) + last.bias
        # A single linear layer: the whole network is first; its head i for row i.
        return h.diagonal(dim1=-2, dim2=-1)


class MATD3Policy(BasePolicy):
    """Actor, critics and their targets for :class:`~sb3_cacc.matd3.MATD3` (TD3Policy's layout).

    :param net_arch: ``dict(pi=[...], qf=[...])`` or one list for both; ``pi`` is the MLP after
        the actor's features extractor, ``qf`` the centralized critics' hidden layers
    :param n_critics: 2 for TD3's clipped double Q, 1 for MADDPG
    :param n_agents: platoon size ``N`` (the critics' input width depends on it)
    :param share_parameters: one actor and one critic set for all agents (default), or one per agent
    :param critic_action_dim: width of each agent's action input to the critics (default: the
        action space's; 1 when the critics value the executed command, ``critic_action="executed"``)
    """

    actor: MultiAgentActor
    actor_target: MultiAgentActor
    critic: CentralizedCritic
    critic_target: CentralizedCritic
    default_net_arch: dict[str, list[int]] = {"pi": [64, 64], "qf": [128, 128]}

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box, lr_schedule: Schedule,
                 net_arch: list[int] | dict[str, list[int]] | None = None, activation_fn: type[nn.Module] = nn.ReLU,
                 features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
                 features_extractor_kwargs: dict[str, Any] | None = None, normalize_images: bool = False,
                 optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
                 optimizer_kwargs: dict[str, Any] | None = None, n_critics: int = 2, n_agents: int = 1,
                 share_parameters: bool = True, critic_action_dim: int | None = None) -> None:
        super().__init__(observation_space, action_space, features_extractor_class, features_extractor_kwargs,
                         optimizer_class=optimizer_class, optimizer_kwargs=optimizer_kwargs, squash_output=True,
                         normalize_images=normalize_images)
        self.net_arch = copy.deepcopy(self.default_net_arch) if net_arch is None else net_arch
        self.actor_arch, self.critic_arch = get_actor_critic_arch(self.net_arch)
        self.activation_fn, self.n_critics = activation_fn, n_critics
        self.n_agents, self.share_parameters = int(n_agents), bool(share_parameters)
        self.critic_action_dim = critic_action_dim
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.actor, self.actor_target = self.make_actor(), self.make_actor()
        self.actor_target.load_state_dict(self.actor.state_dict())
        optimizer_class: Any = self.optimizer_class  # SB3 types it as the Optimizer base class (no lr argument)
        self.actor.optimizer = optimizer_class(self.actor.parameters(), lr=lr_schedule(1), **self._optimizer_kwargs())
        self.critic, self.critic_target = self.make_critic(), self.make_critic()
        self.critic_target.load_state_dict(self.critic.state_dict())
        # The algorithm sets the critic's own learning rate (paper: 2.5e-4 vs the actor's 5e-4).
        self.critic.optimizer = optimizer_class(self.critic.parameters(), lr=lr_schedule(1),
                                                **self._optimizer_kwargs())
        self.actor_target.set_training_mode(False)
        self.critic_target.set_training_mode(False)

    def _optimizer_kwargs(self) -> dict[str, Any]:
        """``optimizer_kwargs`` plus ``fused=True`` for Adam/AdamW when the user set none of
        ``fused``, ``foreach``, ``differentiable``: PyTorch's default on CPU is the per-tensor loop,
        several times slower for these small networks (the fused kernels run on CPU, CUDA and MPS).
        Not stored in ``optimizer_kwargs``, so not in saved files either."""
        kwargs = dict(self.optimizer_kwargs)
        if (self.optimizer_class in (th.optim.Adam, th.optim.AdamW)
                and not {"fused", "foreach", "differentiable"} & kwargs.keys()):
            kwargs["fused"] = True
        return kwargs

    def make_actor(self) -> MultiAgentActor:
        # SB3's BasePolicy stores its spaces as gymnasium.Space; this policy is built on Boxes.
        return MultiAgentActor(self.observation_space, self.action_space,  # type: ignore[arg-type]
                               self.actor_arch, self.n_agents,
                               self.share_parameters, self.features_extractor_class, self.features_extractor_kwargs,
                               self.activation_fn, self.normalize_images).to(self.device)

    def make_critic(self) -> CentralizedCritic:
        return CentralizedCritic(self.observation_space, self.action_space,  # type: ignore[arg-type]
                                 self.critic_arch, self.n_agents,
                                 self.share_parameters, self.n_critics, self.activation_fn,
                                 self.normalize_images, self.critic_action_dim).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(net_arch=self.net_arch, activation_fn=self.activation_fn, n_critics=self.n_critics,
                    lr_schedule=self._dummy_schedule, optimizer_class=self.optimizer_class,
                    optimizer_kwargs=self.optimizer_kwargs, features_extractor_class=self.features_extractor_class,
                    features_extractor_kwargs=self.features_extractor_kwargs, n_agents=self.n_agents,
                    share_parameters=self.share_parameters, critic_action_dim=self.critic_action_dim)
        return data

    def forward(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(observation, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self.actor._predict(observation)  # TD3's actor is deterministic either way

    def set_training_mode(self, mode: bool) -> None:
        # Called twice per VecEnv step by the learner; the recursive ``train(mode)`` over every
        # submodule is skipped when the actor and critic are already in that mode.
        if self.actor.training != mode or self.critic.training != mode or self.training != mode:
            self.actor.set_training_mode(mode)
            self.critic.set_training_mode(mode)
            self.training = mode


class MlpPolicy(MATD3Policy):
    """MLP actor on the flat local observation (MADDPG's actor); centralized MLP critics."""


class AttentionPolicy(MATD3Policy):
    """DAMARL's actor: :class:`~sb3_cacc.common.torch_layers.AttentionExtractor` then a linear
    ``tanh`` head; centralized MLP critics."""

    default_net_arch = {"pi": [], "qf": [128, 128]}

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box, lr_schedule: Schedule,
                 net_arch: list[int] | dict[str, list[int]] | None = None, activation_fn: type[nn.Module] = nn.ReLU,
                 features_extractor_class: type[BaseFeaturesExtractor] = AttentionExtractor,
                 features_extractor_kwargs: dict[str, Any] | None = None, normalize_images: bool = False,
                 optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
                 optimizer_kwargs: dict[str, Any] | None = None, n_critics: int = 2, n_agents: int = 1,
                 share_parameters: bool = True, critic_action_dim: int | None = None) -> None:
        super().__init__(observation_space, action_space, lr_schedule, net_arch, activation_fn,
                         features_extractor_class, features_extractor_kwargs, normalize_images, optimizer_class,
                         optimizer_kwargs, n_critics, n_agents, share_parameters, critic_action_dim)


__all__ = ["AgentStack", "AgentActor", "MultiAgentActor", "CentralizedCritic", "MATD3Policy", "MlpPolicy",
           "AttentionPolicy"]
