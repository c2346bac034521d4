"""DAMARL's learner: multi-agent TD3 with centralized critics (docs/spec.md §9), and MADDPG.

MATD3 (Ackermann et al. 2019, "Reducing Overestimation Bias in Multi-Agent Domains Using
Double Centralized Critics", arXiv:1910.01465) is MADDPG (Lowe et al. 2017, arXiv:1706.02275)
with TD3's three changes (Fujimoto et al. 2018, arXiv:1802.09477): clipped double Q, target
policy smoothing and delayed actor updates. Subclassed from SB3's :class:`TD3`. Of SB3's
methods it overrides twelve: ``train`` (the update rule), ``collect_rollouts`` and
``_sample_action`` (platoon counters and metrics, one actor call per step), ``save`` (the JSON
description), ``_setup_model``, ``_setup_learn``, ``set_env`` (platoon shape, buffer, filter),
``learn`` (docstring and log name), ``_init_callback`` (progress bar in platoon steps),
``_update_learning_rate`` (separate actor and critic schedules), ``dump_logs`` and
``_excluded_save_params``.

Extension points, declared and documented on the class (the warm start of
:mod:`sb3_cacc.warm_start` uses them, nothing reaches into private state): :meth:`set_teacher`
and :meth:`teacher_actions` (a controller as actor regulariser), :attr:`freeze_actor` (critic-only
updates), :attr:`platoon_shape`, :meth:`silent_logger` and :meth:`store_platoon_transition`.

Defaults: the learner of ``sb3_cacc train --algo damarl`` (``sb3_cacc/configs/damarl.yaml``,
whose ``learner`` section holds the same values; :class:`MADDPG`'s those of ``maddpg.yaml``), the
paper's update rule with the from-scratch options below; the paper's own hyperparameters are
``sb3_cacc/configs/damarl_paper.yaml``. Learning from scratch needs four options beyond the paper's
update rule (docs/learner.md has the evidence): the critic of the *executed* command
(``critic_action="executed"``: the OVM filter's output ``u*``, with the actor's gradient
through a differentiable copy of the filter, :class:`~sb3_cacc.matd3.executed.ExecutedCommand`),
``n_steps``-step returns (an action delay of ``k`` steps needs ``n > k`` before the reward of an
action reaches its own TD target), ``reward_scale`` on the learner's rewards, and ``actor_reg``, an
L2 penalty on the actor's pre-``tanh`` output that keeps it out of the saturated corners of the
action box.

Counting: ``num_timesteps``, ``total_timesteps`` and ``learning_starts`` count *platoon
steps* (one step of one platoon, the paper's "environment steps"); ``buffer_size`` counts
platoon transitions; ``train_freq`` counts ``VecEnv.step`` calls and ``gradient_steps`` is per
update, as in SB3 (``gradient_steps=-1``: one gradient step per platoon step collected).
"""

from __future__ import annotations

import contextlib
import io
import os
import pathlib
import warnings
from collections import deque
from typing import Any, ClassVar, Iterator, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, VectorizedActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.save_util import open_path
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutReturn, Schedule, \
    TrainFreq
from stable_baselines3.common.utils import FloatSchedule, polyak_update, safe_mean, should_collect_more_steps, \
    update_learning_rate
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F

from ..common import acceleration
from ..common.guards import require_finite
from ..common.noise import DEFAULT_NOISE_STD, DEFAULT_NOISE_TYPE, exploration_noise
from ..steps import resolve_n_steps
from .buffers import PlatoonReplayBuffer
from .executed import ExecutedCommand
from .policies import AttentionPolicy, CentralizedCritic, MATD3Policy, MlpPolicy, MultiAgentActor

CRITIC_ACTIONS = ("proposal", "executed")
ACTOR_OBJECTIVES = ("own", "normalized", "platoon")
"""What the centralized critics take as each agent's action: the policy's proposal (the paper's
Algorithm 1 read literally) or the command the env executes (the OVM filter's ``u*``)."""
SATURATION = 0.99
"""An action component counts as saturated when ``|tanh(x)| > SATURATION`` (``train/actor_saturation_*``)."""

@contextlib.contextmanager
def _frozen(parameters: list[th.Tensor]) -> Iterator[None]:
    """The ``parameters`` as constants (``requires_grad=False``) inside the block, restored after."""
    params = [p for p in parameters if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class SlotGaussianNoise(VectorizedActionNoise):
    """SB3's :class:`VectorizedActionNoise` of one :class:`NormalActionNoise`, drawn for all
    slots in one ``np.random.normal`` call instead of one call per slot (the same numbers; SB3's
    wrapper calls each slot's copy, ~64 calls per VecEnv step here):
    :func:`~sb3_cacc.common.acceleration.normal_noise_draw`, else SB3's own."""

    def __call__(self) -> np.ndarray:
        draw = acceleration.normal_noise_draw(self.base_noise, self.n_envs)
        return super().__call__() if draw is None else draw


SelfMATD3 = TypeVar("SelfMATD3", bound="MATD3")


def platoon_size(env: VecEnv | None, n_agents: int | None = None) -> tuple[int, int] | None:
    """``(n_platoons, n_agents)`` of a VecEnv whose slots are agents grouped by platoon.

    The platoon size comes from ``n_agents`` or the env's ``n_agents`` attribute; raises
    ``ValueError`` when it is unknown or ``num_envs`` is not a multiple of it.
    """
    if env is None:
        return None
    n = getattr(env, "n_agents", None)
    if n is not None and n_agents is not None and int(n) != int(n_agents):
        raise ValueError(f"n_agents={n_agents} contradicts the env's platoon size {n}")
    n = n if n is not None else n_agents
    if n is None:
        raise ValueError(f"cannot tell the platoon size of {type(env).__name__}: pass n_agents=... or use "
                         "sb3_cacc.envs.make_vec_env / sb3_cacc.matd3.make_supersuit_vec_env")
    n = int(n)
    if n < 1 or env.num_envs % n:
        raise ValueError(f"the VecEnv has num_envs={env.num_envs} slots, which is not a multiple of the platoon "
                         f"size n_agents={n}; slot p * N + i must be agent i of platoon p")
    return env.num_envs // n, n


class MATD3(TD3):
    """Multi-agent TD3 with decentralized actors and centralized twin critics (DAMARL, docs/spec.md §9).

    Takes any VecEnv whose slots are agents grouped by platoon (slot ``p * N + i`` is agent ``i``
    of platoon ``p``): :func:`sb3_cacc.envs.make_vec_env`, or a PettingZoo env vectorized with
    SuperSuit through :class:`sb3_cacc.matd3.SuperSuitVecEnv`. Rewards are per agent.

    The defaults are the learner of ``sb3_cacc train --algo damarl`` (``sb3_cacc/configs/damarl.yaml``;
    ``tests/test_defaults.py`` compares them key by key); the paper's values are given where they differ
    (all of them: ``sb3_cacc/configs/damarl_paper.yaml``).

    :param policy: ``"AttentionPolicy"`` (DAMARL's actor), ``"MlpPolicy"`` or a policy class
    :param env: the agent-slot VecEnv
    :param learning_rate: the **actor's** learning rate, float or schedule (SB3's name; paper: 5e-4)
    :param critic_learning_rate: the **critics'** learning rate, float or schedule (paper: 2.5e-4).
        These are the two names of the two rates, here and in a config's ``learner`` section
    :param buffer_size: replay capacity in platoon transitions (paper: not given; 1M before issue 28)
    :param learning_starts: platoon steps of uniform random actions before learning (SB3's 100 before
        issue 28)
    :param batch_size: platoon transitions per gradient step (256 before issue 28)
    :param tau: Polyak coefficient of the target networks
    :param gamma: discount (paper: 0.99)
    :param train_freq: update every ``train_freq`` VecEnv steps (SB3 semantics)
    :param gradient_steps: gradient steps per update (SB3 semantics); -1: one per platoon step
        collected (before issue 28). The default 3 is per VecEnv step: 3 per 16 platoon steps on the
        damarl config's 16 platoons
    :param action_noise: exploration noise (on actions scaled to [-1, 1]). **Unlike SB3**, ``None``
        (the default) does not mean "no noise": it builds Gaussian noise of std ``exploration_noise``
        (the damarl config's ``noise_type: normal, noise_std: 0.1``); ``exploration_noise=0`` turns
        exploration noise off (what ``sb3_cacc train`` passes for ``learner.noise_type: none``)
    :param exploration_noise: std of the default Gaussian exploration noise; 0 turns it off
    :param policy_delay: critic updates per actor and target update (TD3)
    :param target_policy_noise: std of the target policy smoothing noise (TD3); 0 turns it off
    :param target_noise_clip: clip of the smoothing noise
    :param share_parameters: one actor and one critic set for all agents (default), or one per agent
    :param n_agents: platoon size, when the env has no ``n_agents`` attribute
    :param check_finite: stop with :class:`~sb3_cacc.common.guards.TrainingDivergedError` (a
        ``FloatingPointError``) on NaN/inf observations, rewards or losses
    :param critic_action: ``"executed"`` (default: the critics see the executed command ``u*/u_max``;
        the actor's gradient flows through the filter) or ``"proposal"`` (they see the policy's
        action: the paper's Algorithm 1 read literally). ``"executed"`` needs an env with ``config``
        and ``last_info`` (``make_vec_env``; with the OVM filter, its ``pipeline`` too): on other
        VecEnvs pass ``critic_action="proposal"``
    :param n_steps: n-step returns (1 = TD(0), the paper's); with an action delay of ``k`` steps use
        ``n > k``. ``"auto"`` (default): the env's largest action delay in steps + 1
        (:func:`sb3_cacc.steps.resolve_n_steps`; 1 for an env without ``config``)
    :param reward_scale: factor on the rewards the learner sees (not on any metric; paper: 1)
    :param actor_reg: weight of the penalty ``mean(x²)`` on the actor's pre-``tanh`` output (paper: 0)
    :param normalize_targets: per-agent target normalisation (issue 27): each agent's TD error in
        the critic loss is divided by ``σ_i``, a running estimate of the standard deviation of agent
        ``i``'s TD targets, so that one critic's ``N`` heads learn on comparable scales — PopArt's
        statistics (van Hasselt et al. 2016) without its output rescaling: the networks still output
        unnormalised values. Off by default (the paper's plain MSE)
    :param actor_objective: what the shared actor ascends: ``"own"`` (``mean_i Q_1,i`` with the other
        agents' actions from the buffer, each agent its own value: MADDPG's, the default),
        ``"normalized"`` (``mean_i Q_1,i / σ_i``, every agent weighted equally whatever its scale;
        needs ``normalize_targets``) or ``"platoon"`` (``mean_i Q_1,i`` with every agent's action
        from the current actor: a centralised policy gradient of the platoon's value, FACMAC's)
    :param actor_learning_starts: platoon steps before the actor's first update (issue 27, P17): from
        ``learning_starts`` until then the updates train the critics (and move the targets) only, a
        critic warm-up on the replay data of the initial actor. 0 (default): the actor learns from
        ``learning_starts`` on, as in TD3
    :param compile_updates: run the update's TD targets, critic loss and actor loss through
        ``torch.compile`` (inductor, with :func:`sb3_cacc.common.acceleration.compile_update`'s ReLU
        pass; needs a C++ compiler). The same update up to float rounding, ~1.3-1.5x the gradient
        steps per second on one CPU core after ~30-60 s of compilation at the first ``train``
        (docs/learner.md). ``"auto"`` (the default): compiled when ``learn`` runs to at least
        :data:`~sb3_cacc.common.acceleration.AUTO_COMPILE_STEPS` (100k) platoon steps on a CPU
        with a C++ compiler, eager otherwise (:func:`~sb3_cacc.common.acceleration.compiles_updates`;
        decided at each ``learn``, by the step that run ends at). A part of the :attr:`accelerated` update
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy,
                                                             "AttentionPolicy": AttentionPolicy}
    policy: MATD3Policy  # type: ignore[assignment]  # SB3 types TD3.policy as TD3Policy
    actor: MultiAgentActor  # type: ignore[assignment]  # ... and these as its single-agent networks
    actor_target: MultiAgentActor  # type: ignore[assignment]
    critic: CentralizedCritic  # type: ignore[assignment]
    critic_target: CentralizedCritic  # type: ignore[assignment]
    replay_buffer: PlatoonReplayBuffer
    counts_platoon_steps: ClassVar[bool] = True
    """``num_timesteps`` counts platoon steps (:mod:`sb3_cacc.steps`)."""
    teacher: Any
    """The controller of :meth:`set_teacher` (``None``: plain MATD3)."""
    teacher_q_weight: float | None
    freeze_actor: bool
    """While True, :meth:`train` updates the critics and the targets only (a critic warm-up)."""
    accelerated: bool = True
    """The one switch of the update's speed paths (:mod:`sb3_cacc.common.acceleration`). True (the
    default): :meth:`train` runs :meth:`_train_accelerated`: grouped sampling and TD targets, the
    lean fused-Adam step, one foreach Polyak update and, with ``compile_updates``, the compiled
    losses. False: the plain reference, SB3's ``TD3.train`` step by step (``compile_updates`` then
    has no effect). The same update up to float rounding and the order of the replay draws; with
    ``normalize_targets`` the TD-target statistics move once per group of steps sharing their target
    networks when accelerated, once per step in the reference (the same with ``policy_delay=1``).
    A class attribute: set it on a model (saved with it) or a subclass."""

    def __init__(
        self,
        policy: str | type[MATD3Policy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 1e-4,
        critic_learning_rate: float | Schedule = 5e-4,
        buffer_size: int = 200_000,
        learning_starts: int = 5_000,
        batch_size: int = 128,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 3,
        action_noise: ActionNoise | None = None,
        exploration_noise: float = DEFAULT_NOISE_STD,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        policy_delay: int = 2,
        target_policy_noise: float = 0.2,
        target_noise_clip: float = 0.5,
        share_parameters: bool = True,
        n_agents: int | None = None,
        check_finite: bool = True,
        critic_action: str = "executed",
        n_steps: int | str = "auto",
        reward_scale: float = 0.1,
        actor_reg: float = 0.01,
        normalize_targets: bool = False,
        actor_objective: str = "own",
        actor_learning_starts: int = 0,
        compile_updates: bool | str = "auto",
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if n_steps != "auto" and isinstance(n_steps, str):
            raise ValueError(f"n_steps must be an integer >= 1 or 'auto', got {n_steps!r}")
        n_steps = resolve_n_steps(n_steps, env)
        super().__init__(policy, env, learning_rate, buffer_size, learning_starts, batch_size, tau, gamma,  # type: ignore[arg-type]  # noqa: E501 (SB3 types the policy as TD3Policy and env as required)
                         train_freq, gradient_steps, action_noise=action_noise, n_steps=int(n_steps),
                         replay_buffer_class=replay_buffer_class, replay_buffer_kwargs=replay_buffer_kwargs,
                         optimize_memory_usage=optimize_memory_usage, policy_delay=policy_delay,
                         target_policy_noise=target_policy_noise, target_noise_clip=target_noise_clip,
                         stats_window_size=stats_window_size, tensorboard_log=tensorboard_log,
                         policy_kwargs=policy_kwargs, verbose=verbose, seed=seed, device=device,
                         _init_setup_model=False)
        if critic_action not in CRITIC_ACTIONS:
            raise ValueError(f"critic_action={critic_action!r} is not known; allowed: {', '.join(CRITIC_ACTIONS)}")
        if int(n_steps) < 1 or not reward_scale > 0 or actor_reg < 0:
            raise ValueError(f"need n_steps >= 1, reward_scale > 0 and actor_reg >= 0; got {n_steps}, "
                             f"{reward_scale}, {actor_reg}")
        self.critic_action = critic_action
        self.reward_scale, self.actor_reg = float(reward_scale), float(actor_reg)
        self.normalize_targets = bool(normalize_targets)
        if actor_objective not in ACTOR_OBJECTIVES:
            raise ValueError(f"actor_objective={actor_objective!r} is not known; allowed: "
                             + ", ".join(ACTOR_OBJECTIVES))
        if actor_objective == "normalized" and not self.normalize_targets:
            raise ValueError("actor_objective='normalized' divides by the TD targets' std: set normalize_targets=True")
        self.actor_objective = actor_objective
        if int(actor_learning_starts) < 0:
            raise ValueError(f"actor_learning_starts must be >= 0 platoon steps, got {actor_learning_starts}")
        self.actor_learning_starts = int(actor_learning_starts)
        self._target_moments: th.Tensor | None = None  # (2, N): running mean and mean square of the TD targets
        if compile_updates not in acceleration.COMPILE_SETTINGS:
            raise ValueError(f"compile_updates must be True, False or 'auto', got {compile_updates!r}")
        self.compile_updates: bool | str = compile_updates if compile_updates == "auto" else bool(compile_updates)
        if self.compile_updates is True:
            acceleration.require_cxx_compiler()
        self.teacher, self.teacher_q_weight, self.freeze_actor = None, None, False
        self.critic_learning_rate = critic_learning_rate
        self.exploration_noise = exploration_noise
        self.check_finite = check_finite
        self.share_parameters = bool(share_parameters)
        self._env_n_agents = n_agents
        size = platoon_size(self.env, n_agents)
        self.n_agents = size[1] if size else int(n_agents or 1)  # on load, the saved value replaces it
        self.policy_kwargs = {**self.policy_kwargs, "n_agents": self.n_agents,
                              "share_parameters": self.share_parameters}
        if critic_action == "executed":
            self.policy_kwargs["critic_action_dim"] = 1
        if _init_setup_model:
            self._setup_model()

    # -- setup ------------------------------------------------------------------------------
    def _setup_model(self) -> None:
        # ``n_agents`` is the model's platoon size (its critics' width); on load it is the saved one.
        self._env_platoon = platoon_size(self.env, getattr(self, "_env_n_agents", None))
        env_agents = self._env_platoon[1] if self._env_platoon else self.n_agents
        if self._env_platoon and env_agents != self.n_agents and not self.share_parameters:
            raise ValueError(f"this model has per-agent parameters for {self.n_agents} agents; the env's platoons "
                             f"have {env_agents}")
        if self.replay_buffer_class is None:
            self.replay_buffer_class = PlatoonReplayBuffer
        if issubclass(self.replay_buffer_class, PlatoonReplayBuffer):
            self.replay_buffer_kwargs = {**self.replay_buffer_kwargs, "n_agents": env_agents,
                                         "n_steps": self.n_steps, "gamma": self.gamma,
                                         "extras": self.critic_action == "executed"}
        elif self.critic_action == "executed" or self.n_steps > 1:
            raise ValueError("critic_action='executed' and n_steps > 1 need a PlatoonReplayBuffer")
        self._executed = self._executed_command(self.env)
        self._presence_column = self._ego_presence_column()
        with warnings.catch_warnings():  # SB3 warns that n_steps is "ignored" with a custom buffer: ours takes it
            warnings.filterwarnings("ignore", message=".*n_steps.*is ignored because a custom")
            super()._setup_model()
        self.critic_lr_schedule = FloatSchedule(self.critic_learning_rate)
        update_learning_rate(self.critic.optimizer, self.critic_lr_schedule(1.0))
        if self.action_noise is None:
            self.action_noise = exploration_noise(DEFAULT_NOISE_TYPE, self.exploration_noise,
                                                  get_action_dim(self.action_space))

    def _setup_learn(self, total_timesteps: int, callback: MaybeCallback = None, reset_num_timesteps: bool = True,
                     tb_log_name: str = "run", progress_bar: bool = False) -> tuple[int, BaseCallback]:
        if self._env_platoon is None:
            raise ValueError("learn() needs an environment: pass env= to the constructor or to load()")
        if self._env_platoon[1] != self.n_agents:
            raise ValueError(f"this model's centralized critics were built for platoons of {self.n_agents} agents; "
                             f"the env's platoons have {self._env_platoon[1]}: it can act on this env "
                             "(predict) but not train on it")
        noise = self.action_noise
        if isinstance(noise, VectorizedActionNoise) and self.env is not None and noise.n_envs != self.env.num_envs:
            self.action_noise = noise.base_noise  # re-vectorized for this env below
        if reset_num_timesteps or getattr(self, "_platoon_episodes", None) is None:
            self._platoon_episodes: deque = deque(maxlen=self._stats_window_size)
        self._filter_counts = np.zeros(2)  # (agent steps with the OVM branch, agent steps)
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        # compile_updates="auto": compiled for a long run (SB3's _total_timesteps: the step this run ends at)
        self._compile_now = acceleration.compiles_updates(self.compile_updates, self._total_timesteps, self.device)
        noise = self.action_noise
        if type(noise) is VectorizedActionNoise and type(noise.base_noise) is NormalActionNoise:
            self.action_noise = SlotGaussianNoise(noise.base_noise, noise.n_envs)
        return result

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        super().set_env(env, force_reset)
        self._env_platoon = platoon_size(self.env, getattr(self, "_env_n_agents", None))
        self._executed = self._executed_command(self.env)

    def _ego_presence_column(self) -> int | None:
        """Column of the ego token's presence flag in an agent's observation, when the space
        carries a token layout (an absent agent of a smaller platoon has flag 0, issue 14)."""
        from ..common.torch_layers import read_token_layout

        try:
            return read_token_layout(self.observation_space)[2]  # type: ignore[arg-type]  # a Box or fails
        except (ValueError, AttributeError, TypeError):
            return None

    def agent_mask(self, obs: th.Tensor) -> th.Tensor | None:
        """``(B, N)`` float presence of each agent in platoon observations ``(B, N, D)``, or ``None``
        when every agent is present (fixed platoon sizes: the update is then exactly the unmasked one).

        Platoons drawn smaller than the model's ``N`` slots (``randomize.n_vehicles``, issue 14)
        have absent agents: their actions are zeroed in the critics' input and their values are
        left out of the critic and actor losses (the "masked agents up to N_max" critic)."""
        return self._step_masks(obs, 1, len(obs))[0]

    def _step_masks(self, obs: th.Tensor, size: int, batch_size: int) -> list[th.Tensor | None]:
        """:meth:`agent_mask` of each of the ``size`` batches of ``obs`` ``(size * batch_size, N, D)``,
        with one check (and one device sync) for all of them: train() calls it once per group of
        gradient steps instead of once per step."""
        col = getattr(self, "_presence_column", None)
        if col is None:
            return [None] * size
        present = obs[..., col] > 0.5  # (size * B, N)
        full = present.reshape(size, -1).all(dim=1).tolist()
        dtype = obs.dtype if obs.is_floating_point() else th.float32
        return [None if f else present[k * batch_size : (k + 1) * batch_size].to(dtype) for k, f in enumerate(full)]

    @staticmethod
    def _masked_mse(q: th.Tensor, target: th.Tensor, mask: th.Tensor | None) -> th.Tensor:
        """``F.mse_loss`` over the present agents only."""
        if mask is None:
            return F.mse_loss(q, target)
        return ((q - target) ** 2 * mask).sum() / mask.sum().clamp_min(1.0)

    def _executed_command(self, env: VecEnv | None) -> ExecutedCommand | None:
        """The differentiable filter of ``env`` for ``critic_action="executed"`` (``None`` otherwise)."""
        if getattr(self, "critic_action", "proposal") != "executed" or env is None:
            return None
        config = getattr(env, "config", None)
        if config is None or not hasattr(env, "last_info"):
            raise ValueError("critic_action='executed' needs the env's settings and executed commands: use "
                             "sb3_cacc.envs.make_vec_env (or critic_action='proposal')")
        command = ExecutedCommand(config)
        command.prepare(self.device)
        if command.needs_state and not hasattr(env, "pipeline"):
            raise ValueError("critic_action='executed' with the OVM filter needs the filter's state from "
                             "sb3_cacc.envs.make_vec_env; this env does not report it (use critic_action='proposal')")
        return command

    def _excluded_save_params(self) -> list[str]:
        return super()._excluded_save_params() + ["_platoon_episodes", "_filter_counts", "_env_platoon", "teacher",
                                                  "_executed", "_saturation", "_presence_column", "_compiled_updates",
                                                  "_update_state", "_compile_now"]

    def set_teacher(self, teacher: Any, q_weight: float | None) -> None:
        """Regularise the actor towards ``teacher`` (a bound :mod:`sb3_cacc.controllers` controller):
        the actor loss becomes ``-q_weight · Q / mean|Q| + ‖μ(o) − teacher(o)‖²`` (TD3+BC's form).
        ``q_weight=None`` removes the teacher (plain MATD3). Not saved with the model."""
        self.teacher = None if q_weight is None else teacher
        self.teacher_q_weight = None if q_weight is None else float(q_weight)

    def teacher_actions(self, obs: th.Tensor, teacher: Any = None) -> th.Tensor:
        """``teacher``'s (default: the :meth:`set_teacher` one's) actions on platoon observations
        ``(B, N, D)``, scaled to [-1, 1] like the actor's."""
        flat = obs.reshape(-1, obs.shape[-1]).detach().cpu().numpy()
        action, _ = (teacher or self.teacher).predict(flat, deterministic=True)
        scaled = self.policy.scale_action(np.asarray(action, dtype=np.float32))
        return th.as_tensor(scaled, device=obs.device).reshape(obs.shape[:-1] + (-1,))

    @property
    def platoon_shape(self) -> tuple[int, int] | None:
        """``(n_platoons, n_agents)`` of the env the model runs on (``None`` without an env)."""
        return self._env_platoon

    @contextlib.contextmanager
    def silent_logger(self) -> Iterator[None]:
        """Give a model that has no logger yet a silent one while the block runs (updates outside
        :meth:`learn`, e.g. a warm start, record scalars); afterwards :meth:`learn` builds its own
        (TensorBoard) logger as usual. A logger the user set stays as it is."""
        if getattr(self, "_logger", None) is not None:
            yield
            return
        from stable_baselines3.common.logger import Logger

        self.set_logger(Logger(folder=None, output_formats=[]))
        try:
            yield
        finally:
            self._custom_logger = False  # SB3's flag: learn() configures its logger again

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        """SB3's, with the progress bar in platoon steps (SB3's own adds agent slots per step)."""
        if progress_bar:
            from stable_baselines3.common.callbacks import ConvertCallback

            from ..steps import PlatoonProgressBarCallback

            if callback is None or isinstance(callback, list):
                items = list(callback or [])
            else:
                items = [callback if isinstance(callback, BaseCallback) else ConvertCallback(callback)]
            callback = items + [PlatoonProgressBarCallback()]
        return super()._init_callback(callback, progress_bar=False)

    # -- rollouts ---------------------------------------------------------------------------
    def collect_rollouts(self, env: VecEnv, callback: BaseCallback, train_freq: TrainFreq,
                         replay_buffer: ReplayBuffer, action_noise: ActionNoise | None = None,
                         learning_starts: int = 0, log_interval: int | None = None) -> RolloutReturn:
        """SB3's loop with platoon counters: ``num_timesteps`` grows by ``P`` per VecEnv step and an
        episode is a platoon episode."""
        self.policy.set_training_mode(False)
        assert self._env_platoon is not None, "learn() checks the env first"
        n_platoons, n = self._env_platoon
        steps, episodes = 0, 0
        callback.on_rollout_start()
        while should_collect_more_steps(train_freq, steps, episodes):
            actions, buffer_actions = self._sample_action(learning_starts, action_noise, env.num_envs)
            new_obs, rewards, dones, infos = env.step(actions)
            self.num_timesteps += n_platoons  # this step's count: where a NaN guard's message says it happened
            if self.check_finite:
                self._check_finite("observations from the env", new_obs)
                self._check_finite("rewards from the env", rewards)
            steps += 1
            callback.update_locals(locals())
            if not callback.on_step():
                return RolloutReturn(steps * n_platoons, episodes, continue_training=False)
            self._update_info_buffer(infos, dones)
            self._record_platoon_stats(env, dones, infos)
            self.store_platoon_transition(env, replay_buffer, buffer_actions, new_obs, rewards, dones, infos)
            self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
            self._on_step()
            for p in np.flatnonzero(np.asarray(dones).reshape(n_platoons, n).any(axis=1)):
                episodes += 1
                self._episode_num += 1
                if action_noise is not None:
                    action_noise.reset(**({"indices": list(range(p * n, (p + 1) * n))} if env.num_envs > 1 else {}))
                if log_interval is not None and self._episode_num % log_interval == 0:
                    self.dump_logs()
        callback.on_rollout_end()
        return RolloutReturn(steps * n_platoons, episodes, continue_training=True)

    def _sample_action(self, learning_starts: int, action_noise: ActionNoise | None = None,
                       n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """SB3's, with the policy's actions from one actor call (not ``predict``'s checks and
        unscale/rescale round trip): the same actions, a fraction of the per-step overhead."""
        if self.num_timesteps < learning_starts or not isinstance(self.action_space, spaces.Box):
            return super()._sample_action(learning_starts, action_noise, n_envs)
        with th.no_grad():
            scaled = self.policy._predict(th.as_tensor(self._last_obs, device=self.device)).cpu().numpy()
        if action_noise is not None:
            scaled = np.clip(scaled + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled), scaled

    def store_platoon_transition(self, env: Any, replay_buffer: ReplayBuffer, buffer_actions: np.ndarray,
                                 new_obs: Any, rewards: np.ndarray, dones: np.ndarray,
                                 infos: list[dict[str, Any]]) -> None:
        """SB3's ``_store_transition``, after staging the executed commands and filter states of
        ``env.last_info`` when the buffer keeps them (``critic_action="executed"``)."""
        if isinstance(replay_buffer, PlatoonReplayBuffer) and replay_buffer.extras:
            info = env.last_info
            u_max = env.config.preset.u_max
            replay_buffer.stage_extras(np.asarray(info["command"]) / u_max, info.get("filter_state"),
                                       info.get("filter_next_state"))
        self._store_transition(replay_buffer, buffer_actions, new_obs, rewards, dones, infos)

    def _record_platoon_stats(self, env: VecEnv, dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """Platoon episode returns per agent, collisions (termination), OVM filter branch counts."""
        assert self._env_platoon is not None, "learn() checks the env first"
        n = self._env_platoon[1]
        branch = getattr(env, "last_info", {}).get("filter_ovm")
        if branch is not None:
            self._filter_counts += np.array([np.count_nonzero(branch), np.size(branch)])
        for p in np.flatnonzero(np.asarray(dones)[::n]):
            slots = infos[p * n : (p + 1) * n]
            returns = [info.get("episode", {}).get("r", np.nan) for info in slots]
            collision = not slots[0].get("TimeLimit.truncated", False)  # collisions are the only termination
            self._platoon_episodes.append({"r": returns, "collision": collision})

    def _check_finite(self, what: str, value: Any) -> None:
        """The package's NaN guard (:func:`~sb3_cacc.common.guards.require_finite`), with where it happened."""
        require_finite(value, lambda: f"MATD3 stopped: NaN or inf in {what} at platoon step {self.num_timesteps} "
                                      f"(update {self._n_updates}); the parameters and any saved checkpoint are "
                                      "from before this step")

    def record_rollout_stats(self) -> None:
        """Record the rollout metrics (platoon returns, collision rate, filter override rate) in
        the logger; :meth:`dump_logs` calls it, a fixed-interval logging callback may too."""
        episodes = list(getattr(self, "_platoon_episodes", None) or [])
        if episodes:
            returns = np.array([e["r"] for e in episodes], dtype=np.float64)  # (episodes, N)
            self.logger.record("rollout/platoon_ep_rew_mean", float(np.nanmean(returns.sum(axis=1))))
            for i, r in enumerate(np.nanmean(returns, axis=0)):
                self.logger.record(f"rollout/agent_{i}_ep_rew_mean", float(r))
            self.logger.record("rollout/collision_rate", safe_mean([e["collision"] for e in episodes]))
        counts = getattr(self, "_filter_counts", None)
        if counts is not None and counts[1] > 0:
            self.logger.record("rollout/filter_override_rate", counts[0] / counts[1])
            counts[:] = 0

    def dump_logs(self) -> None:
        self.record_rollout_stats()
        super().dump_logs()

    # -- the update rule ----------------------------------------------------------------------
    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        """SB3's, with two schedules: the critic's optimizer follows ``critic_learning_rate``,
        every other one the actor's ``learning_rate``."""
        progress = self._current_progress_remaining
        actor_lr, critic_lr = self.lr_schedule(progress), self.critic_lr_schedule(progress)
        self.logger.record("train/learning_rate", actor_lr)
        self.logger.record("train/critic_learning_rate", critic_lr)
        for optimizer in optimizers if isinstance(optimizers, list) else [optimizers]:
            update_learning_rate(optimizer, critic_lr if optimizer is self.critic.optimizer else actor_lr)

    def _critic_actions(self, actions: th.Tensor, states: th.Tensor | None) -> th.Tensor:
        """What the critics take as the agents' actions: ``actions`` (scaled proposals) themselves,
        or the executed command they lead to (``critic_action="executed"``), differentiably."""
        return actions if self._executed is None else self._executed(actions, states)

    @th.no_grad()
    def td_targets(self, samples: Any) -> th.Tensor:
        """Clipped double-Q targets per agent, ``(B, N)``:
        ``y_i = s·r_i + γ^L (1 - d) min_k Q'_k,i(x', ã')`` with ``s = reward_scale``, ``γ^L`` the
        buffer's ``discounts`` (n-step windows; ``γ`` without them) and ``ã'`` the smoothed target
        actions (TD3, Fujimoto et al. eq. 14), as executed commands when the critics value those."""
        next_present = self.agent_mask(samples.next_observations)  # a data-dependent branch: outside the compiled part
        return self._update_function("td_targets")(samples.next_observations, samples.rewards, samples.dones,
                                                   samples.discounts, getattr(samples, "next_states", None),
                                                   next_present)

    def _td_targets(self, next_obs: th.Tensor, rewards: th.Tensor, dones: th.Tensor, discounts: th.Tensor | None,
                    next_states: th.Tensor | None, next_present: th.Tensor | None) -> th.Tensor:
        next_actions = self.actor_target(next_obs)
        if self.target_policy_noise > 0:
            noise = th.randn_like(next_actions) * self.target_policy_noise
            next_actions = (next_actions + noise.clamp(-self.target_noise_clip, self.target_noise_clip)).clamp(-1, 1)
        next_actions = self._critic_actions(next_actions, next_states)
        if next_present is not None:  # absent agents' actions are no input of the critics
            next_actions = next_actions * next_present[..., None]
        next_q = th.stack(self.critic_target(next_obs, next_actions)).min(dim=0).values
        discount = self.gamma if discounts is None else discounts
        return self.reward_scale * rewards + (1 - dones) * discount * next_q

    TARGET_STATS_RATE = 0.01
    """Step size of the running TD-target statistics of ``normalize_targets`` (per group of gradient steps)."""

    @th.no_grad()
    def _target_scale(self, targets: th.Tensor) -> th.Tensor | None:
        """``normalize_targets``: each agent's ``σ_i`` ``(N,)`` after updating the running mean and
        mean square of its TD targets with ``targets`` ``(rows, N)`` (``None`` when off)."""
        if not getattr(self, "normalize_targets", False):
            return None
        moments = th.stack([targets.mean(dim=0), targets.pow(2).mean(dim=0)])
        if self._target_moments is None or self._target_moments.shape != moments.shape:
            self._target_moments = moments
        else:
            self._target_moments.lerp_(moments, self.TARGET_STATS_RATE)
        return self._current_scale()

    def _current_scale(self) -> th.Tensor:
        """``σ_i`` from the running TD-target moments; floored, so that a head whose targets barely
        vary (an agent at equilibrium) is not blown up."""
        assert self._target_moments is not None
        mean, square = self._target_moments
        return (square - mean.pow(2)).clamp_min(0.0).sqrt().clamp_min(0.01 * self.reward_scale)

    def _critic_loss(self, obs: th.Tensor, actions: th.Tensor, target_q: th.Tensor,
                     present: th.Tensor | None, scale: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        """The critics' TD loss (summed over the ``n_critics``; each agent's error divided by its
        ``scale`` when given) and the first critic's mean Q per agent."""
        if present is not None:
            actions = actions * present[..., None]
        current_q = self.critic(obs, actions)
        heads = current_q if scale is None else tuple(q / scale for q in current_q)
        target = target_q if scale is None else target_q / scale
        critic_loss = self._masked_mse(heads[0], target, present)
        for q in heads[1:]:
            critic_loss = critic_loss + self._masked_mse(q, target, present)
        return critic_loss, current_q[0].detach().mean(dim=0)

    def _actor_loss(self, obs: th.Tensor, actions: th.Tensor, states: th.Tensor | None,
                    present: th.Tensor | None, scale: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        """MADDPG's actor loss ``-mean_i Q_1,i(x, a_1..μ_i(o_i)..a_N)`` (each ``Q_1,i`` divided by its
        ``scale`` when given), the others' actions from the buffer — or, with ``actor_objective=
        "platoon"``, the centralised policy gradient ``-mean_i Q_1,i(x, μ_1(o_1)..μ_N(o_N))`` (FACMAC,
        Peng et al. 2021: each agent's action is credited with its effect on every agent's value) —
        plus the teacher and ``actor_reg`` terms, and the saturated fraction per action component."""
        if present is not None:
            actions = actions * present[..., None]
        pre = self.actor.pre_tanh(obs)
        pi = th.tanh(pre)
        own = self._critic_actions(pi, states)
        if present is not None:
            own = own * present[..., None]
        if getattr(self, "actor_objective", "own") == "platoon":  # every agent's action from the actor at once
            q_own = self.critic(obs, own)[0]
        else:
            q_own = self.critic.q1_own(obs, actions, own)
        if scale is not None:
            q_own = q_own / scale
        if present is not None:  # the mean over present agents
            q_own = q_own * present * (present.numel() / present.sum().clamp_min(1.0))
        if self.teacher is None:
            actor_loss = -q_own.mean()
        else:  # TD3+BC form (Fujimoto & Gu 2021): -λ Q / mean|Q| + ‖μ(o) − teacher(o)‖²
            lam = float(self.teacher_q_weight or 0.0) / q_own.abs().mean().detach().clamp_min(1e-6)
            actor_loss = -lam * q_own.mean() + F.mse_loss(pi, self.teacher_actions(obs))
        if self.actor_reg > 0:  # keeps the actor off tanh's flat tails
            actor_loss = actor_loss + self.actor_reg * pre.pow(2).mean()
        return actor_loss, (pi.detach().abs() > SATURATION).float().mean(dim=(0, 1))

    def _update_function(self, name: str) -> Any:
        """``_td_targets``, ``_critic_loss`` or ``_actor_loss``, through ``torch.compile`` when
        :meth:`_compiles` says so (compiled on first use; not saved)."""
        if not self._compiles(name):
            return getattr(self, "_" + name)
        compiled = self.__dict__.setdefault("_compiled_updates", {})
        if name not in compiled:
            acceleration.require_cxx_compiler()  # also for a loaded model (load() does not run the constructor's check)
            compiled[name] = acceleration.GuardSkippingUpdate(getattr(self, "_" + name),
                                                              lambda: self.__dict__.get("_update_state"))
        return compiled[name]

    def _compiled_update_state(self, params: list[th.Tensor]) -> tuple[Any, ...]:
        """What the update functions read besides their arguments, the key of their
        :class:`~sb3_cacc.common.acceleration.GuardSkippingUpdate`: the networks' parameters (identity,
        ``requires_grad``), the networks' modes, the differentiable filter and the hyperparameters
        the update reads."""
        nets = (self.actor, self.actor_target, self.critic, self.critic_target)
        same = acceleration.Same
        return (tuple(map(same, params)), tuple(p.requires_grad for p in params), tuple(m.training for m in nets),
                same(self._executed), self.teacher is None, self.critic_action, getattr(self, "actor_objective", "own"),
                self.target_policy_noise,
                self.target_noise_clip, self.gamma, self.reward_scale, self.actor_reg)

    def _compiling(self) -> bool:
        """Whether the update compiles: ``compile_updates`` as the last ``learn`` resolved it (before
        any ``learn``, e.g. a warm start's direct :meth:`train` calls, ``"auto"`` is eager)."""
        return self.__dict__.get("_compile_now", self.compile_updates is True)

    def _compiles(self, name: str) -> bool:
        """Whether ``_<name>`` runs compiled: when :meth:`_compiling`, on the :attr:`accelerated`
        path, except the actor loss with a teacher (which calls numpy)."""
        return self._compiling() and self.accelerated and not (name == "actor_loss" and self.teacher is not None)

    def _buffer_actions(self, samples: Any) -> th.Tensor:
        """The agents' actions as the critics take them from a batch: ``(B, N, A)`` proposals, or
        ``(B, N, 1)`` executed commands (``critic_action="executed"``)."""
        executed = getattr(samples, "executed", None)
        return samples.actions if executed is None or self.critic_action == "proposal" else executed

    def _actor_scale(self, scale: th.Tensor | None) -> th.Tensor | None:
        """The per-agent scale the actor's objective divides by (``actor_objective="normalized"``)."""
        return scale if getattr(self, "actor_objective", "own") == "normalized" else None

    def _actor_frozen(self) -> bool:
        """Whether this update leaves the actor alone: a critic warm-up, set by hand
        (:attr:`freeze_actor`, :mod:`sb3_cacc.warm_start`) or before ``actor_learning_starts``."""
        return self.freeze_actor or self.num_timesteps < getattr(self, "actor_learning_starts", 0)

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """``gradient_steps`` updates on batches of ``batch_size`` platoon transitions: SB3's
        ``TD3.train`` (sample, TD target, critic step, delayed actor and target steps) on platoons.

        What follows the switch is the plain reference. With :attr:`accelerated` (the default) the
        same update runs through the speed paths, :meth:`_train_accelerated` (equal up to float
        rounding, tests/test_acceleration.py)."""
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        if self.critic_action == "executed" and self._executed is None:
            raise ValueError("critic_action='executed' needs the env to train on: pass env= to the constructor "
                             "or load()")
        if self.accelerated:  # the one switch of the speed paths (sb3_cacc.common.acceleration)
            self._train_accelerated(gradient_steps, batch_size)
            return
        actor_losses, critic_losses, q_values, saturation = [], [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            obs, actions = replay_data.observations, self._buffer_actions(replay_data)
            present = self.agent_mask(obs)  # None when every agent of the batch is present
            target_q = self.td_targets(replay_data)  # (B, N), without gradients
            scale = self._target_scale(target_q)  # None unless normalize_targets
            critic_loss, q_mean = self._critic_loss(obs, actions, target_q, present, scale)
            critic_losses.append(critic_loss.item())
            if self.check_finite:
                self._check_finite("the critic loss", critic_losses[-1])
            q_values.append(q_mean)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            if self._n_updates % self.policy_delay == 0:  # delayed actor and target updates (TD3)
                if not self._actor_frozen():  # a critic warm-up (freeze_actor, actor_learning_starts)
                    actor_loss, saturated = self._actor_loss(obs, actions, getattr(replay_data, "states", None),
                                                             present, self._actor_scale(scale))
                    actor_losses.append(actor_loss.item())
                    saturation.append(saturated)
                    if self.check_finite:
                        self._check_finite("the actor loss", actor_losses[-1])
                    self.actor.optimizer.zero_grad()
                    actor_loss.backward()
                    self.actor.optimizer.step()
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
        self._record_update(actor_losses, critic_losses, q_values, saturation)

    def _train_accelerated(self, gradient_steps: int, batch_size: int) -> None:
        """:meth:`train`'s update through :mod:`~sb3_cacc.common.acceleration` (docs/learner.md).

        Grouped sampling: the steps between two target updates share their target networks, so a
        group's batches are one sample and its TD targets one call; the masks are checked once per
        group; the optimizer steps go through :func:`~sb3_cacc.common.acceleration.adam_step` and
        :func:`~sb3_cacc.common.acceleration.zero_grad`, the target update through one foreach
        :func:`~sb3_cacc.common.acceleration.polyak_update`; the actor's backward computes the
        actor's gradients only. With ``compile_updates``, the TD targets and losses run compiled and
        calls like earlier ones skip Dynamo's guards."""
        actor_params: list[th.Tensor] = list(self.actor.parameters())
        critic_params: list[th.Tensor] = list(self.critic.parameters())
        online_params: list[th.Tensor] = [*critic_params, *actor_params]
        target_params: list[th.Tensor] = [*self.critic_target.parameters(), *self.actor_target.parameters()]
        if len(online_params) != len(target_params):
            raise ValueError("the target networks do not match the online networks")
        groups = acceleration.target_groups(self._n_updates, self.policy_delay, gradient_steps)
        if self._compiling():  # compiled calls like earlier ones skip Dynamo's guard evaluation
            self._update_state = self._compiled_update_state(online_params + target_params)
            with acceleration.skipping_guards():
                self._train_groups(groups, batch_size, online_params, target_params, actor_params, critic_params)
        else:
            self._train_groups(groups, batch_size, online_params, target_params, actor_params, critic_params)

    def _train_groups(self, groups: list[int], batch_size: int, online_params: list[th.Tensor],
                      target_params: list[th.Tensor], actor_params: list[th.Tensor],
                      critic_params: list[th.Tensor]) -> None:
        """The gradient steps of :meth:`_train_accelerated`, in groups of fixed target networks, and their logs."""
        actor_losses, critic_losses, q_values, saturation = [], [], [], []
        buffer = self.replay_buffer
        samples = acceleration.grouped_samples(lambda rows: buffer.sample(rows, env=self._vec_normalize_env), groups,
                                               batch_size, one_call=isinstance(buffer, PlatoonReplayBuffer))
        for size, group in zip(groups, samples):
            group_targets = self.td_targets(group)  # (size * B, N): fixed target networks, one call
            scale = self._target_scale(group_targets)  # None unless normalize_targets
            actor_scale = self._actor_scale(scale)
            group_actions = self._buffer_actions(group)
            masks = self._step_masks(group.observations, size, batch_size)
            for k in range(size):
                self._n_updates += 1
                rows = slice(k * batch_size, (k + 1) * batch_size)
                obs = group.observations[rows]  # (B, N, D): platoons
                actions = group_actions[rows]  # (B, N, A) proposals or (B, N, 1) executed commands
                target_q = group_targets[rows]
                present = masks[k]
                critic_loss, q_mean = self._update_function("critic_loss")(obs, actions, target_q, present, scale)
                critic_losses.append(critic_loss.item())
                if self.check_finite:
                    self._check_finite("the critic loss", critic_losses[-1])
                acceleration.zero_grad(self.critic.optimizer)
                critic_loss.backward()
                acceleration.adam_step(self.critic.optimizer)  # optimizer.step(), without its Python overhead
                q_values.append(q_mean)

                if self._n_updates % self.policy_delay == 0:  # delayed actor and target updates (TD3)
                    if not self._actor_frozen():  # a critic warm-up (freeze_actor, actor_learning_starts)
                        # MADDPG gradient: ∇θ Q_1,i(x, a_1..μ_i(o_i)..a_N), the others' actions from the buffer
                        states = getattr(group, "states", None)
                        states = None if states is None else states[rows]
                        # Compiled, the critic's weights enter as constants: else the compiled backward
                        # would compute their gradients (eager, backward(inputs=...) below skips them).
                        with _frozen(critic_params) if self._compiles("actor_loss") else contextlib.nullcontext():
                            actor_loss, saturated = self._update_function("actor_loss")(obs, actions, states, present,
                                                                                        actor_scale)
                        actor_losses.append(actor_loss.item())
                        saturation.append(saturated)
                        if self.check_finite:
                            self._check_finite("the actor loss", actor_losses[-1])
                        acceleration.zero_grad(self.actor.optimizer)
                        # Gradients for the actor only: the critic's weight gradients are never computed.
                        actor_loss.backward(inputs=actor_params)
                        acceleration.adam_step(self.actor.optimizer)
                    acceleration.polyak_update(online_params, target_params, self.tau)
        self._record_update(actor_losses, critic_losses, q_values, saturation)

    def _record_update(self, actor_losses: list[float], critic_losses: list[float], q_values: list[th.Tensor],
                       saturation: list[th.Tensor]) -> None:
        """The ``train/`` scalars of one :meth:`train` call."""
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
            for d, frac in enumerate(th.stack(saturation).mean(dim=0).tolist()):
                self.logger.record(f"train/actor_saturation_{d}", frac)
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        if self._target_moments is not None:
            for i, sigma in enumerate(self._current_scale().tolist()):
                self.logger.record(f"train/agent_{i}_target_std", sigma)
        for i, q in enumerate(th.stack(q_values).mean(dim=0).tolist()):
            self.logger.record(f"train/agent_{i}_q_mean", q)

    def learn(self: SelfMATD3, total_timesteps: int, callback: MaybeCallback = None, log_interval: int = 4,
              tb_log_name: str = "MATD3", reset_num_timesteps: bool = True, progress_bar: bool = False) -> SelfMATD3:
        """Train for ``total_timesteps`` *platoon* steps (see the module docstring)."""
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

    # -- saving -----------------------------------------------------------------------------
    def save(self, path: str | pathlib.Path | io.BufferedIOBase, exclude: Any = None, include: Any = None) -> None:
        """SB3's zip plus ``sb3_cacc.json``, the plain-JSON description that
        :func:`sb3_cacc.matd3.serialization.safe_load` rebuilds the model from."""
        from .serialization import add_metadata, model_metadata

        buffer = io.BytesIO()
        super().save(buffer, exclude=exclude, include=include)
        add_metadata(buffer, model_metadata(self))
        if isinstance(path, (str, os.PathLike)):
            with open_path(pathlib.Path(path), "w", verbose=0, suffix="zip") as file:
                file.write(buffer.getvalue())
        else:
            path.write(buffer.getvalue())


class MADDPG(MATD3):
    """MADDPG (Lowe et al. 2017), the paper's baseline, as a configuration of :class:`MATD3`.

    One centralized critic per agent (DDPG-style, no clipped double Q: ``policy_kwargs`` gets
    ``n_critics=1``), no target policy smoothing, no policy delay, an MLP actor. The arguments are
    :class:`MATD3`'s (as SB3's DDPG lists TD3's); the defaults are the learner of ``sb3_cacc train
    --algo maddpg`` (``sb3_cacc/configs/maddpg.yaml``): ``policy="MlpPolicy"``, ``policy_delay=1``,
    ``target_policy_noise=0``, ``gradient_steps=2`` (per VecEnv step of the config's 8 platoons) and
    ``critic_action="proposal"`` (its env has no filter: the clipped proposal is executed).
    """

    def __init__(
        self,
        policy: str | type[MATD3Policy] = "MlpPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 1e-4,
        critic_learning_rate: float | Schedule = 5e-4,
        buffer_size: int = 200_000,
        learning_starts: int = 5_000,
        batch_size: int = 128,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 2,
        action_noise: ActionNoise | None = None,
        exploration_noise: float = DEFAULT_NOISE_STD,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        policy_delay: int = 1,
        target_policy_noise: float = 0.0,
        target_noise_clip: float = 0.5,
        share_parameters: bool = True,
        n_agents: int | None = None,
        check_finite: bool = True,
        critic_action: str = "proposal",
        n_steps: int | str = "auto",
        reward_scale: float = 0.1,
        actor_reg: float = 0.01,
        normalize_targets: bool = False,
        actor_objective: str = "own",
        actor_learning_starts: int = 0,
        compile_updates: bool | str = "auto",
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy, env, learning_rate=learning_rate, critic_learning_rate=critic_learning_rate,
            buffer_size=buffer_size, learning_starts=learning_starts, batch_size=batch_size, tau=tau, gamma=gamma,
            train_freq=train_freq, gradient_steps=gradient_steps, action_noise=action_noise,
            exploration_noise=exploration_noise, replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs, optimize_memory_usage=optimize_memory_usage,
            policy_delay=policy_delay, target_policy_noise=target_policy_noise, target_noise_clip=target_noise_clip,
            share_parameters=share_parameters, n_agents=n_agents, check_finite=check_finite,
            critic_action=critic_action, n_steps=n_steps, reward_scale=reward_scale, actor_reg=actor_reg,
            normalize_targets=normalize_targets, actor_objective=actor_objective,
            actor_learning_starts=actor_learning_starts, compile_updates=compile_updates,
            stats_window_size=stats_window_size, tensorboard_log=tensorboard_log,
            policy_kwargs={"n_critics": 1, **(policy_kwargs or {})}, verbose=verbose, seed=seed, device=device,
            _init_setup_model=False)
        if _init_setup_model:
            self._setup_model()

    def learn(self: SelfMATD3, total_timesteps: int, callback: MaybeCallback = None, log_interval: int = 4,
              tb_log_name: str = "MADDPG", reset_num_timesteps: bool = True, progress_bar: bool = False) -> SelfMATD3:
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)


__all__ = ["MATD3", "MADDPG", "SlotGaussianNoise", "platoon_size"]
