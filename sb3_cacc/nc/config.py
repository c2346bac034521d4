"""Settings of the networked A2C family (``ia2c``, ``consenet``, ``neurcomm``): the ``a2c`` section
of a run config. Plain dataclass, no torch: :mod:`sb3_cacc.run_config` imports it without the learners."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Union

from ..registry import LEARNERS, learner, names

NC_ALGOS: tuple[str, ...] = names("nc")
"""The registry's family ``nc`` (:mod:`sb3_cacc.registry`).
``ia2c`` = independent A2C (no communication, no consensus); ``consenet`` = per-agent networks
whose critic parameters are averaged with the neighbours' after every update; ``neurcomm`` =
learned differentiable messages between neighbours (Chu, Chinchali, Katti, ICLR 2020)."""
NC_CLASS_NAMES: dict[str, str] = {name: LEARNERS[name].class_name for name in NC_ALGOS}
"""``--algo`` name -> the class name a model's metadata stores (``algo``)."""
ACTION_TYPES: tuple[str, ...] = ("discrete", "continuous")


@dataclass
class A2CConfig:
    """Hyperparameters of :mod:`sb3_cacc.nc` (defaults: Chu et al.'s CACC configs where they speak)."""

    n_steps: int = 60
    """Rollout length per update, in VecEnv steps (each moves every platoon one step); Chu: 60."""
    learning_rate: float = 5e-4
    """RMSprop step size (Chu: 5e-4, constant)."""
    gamma: float = 0.99
    """Temporal discount."""
    spatial_discount: float = 0.9
    """α: agent i's reward is Σ_j α^|i-j| r_j (Chu's coop_gamma, 0.9 for CACC); 0 = own reward only."""
    entropy_coef: float = 0.05
    """Entropy bonus weight (Chu: 0.05)."""
    value_coef: float = 0.5
    """Value loss weight (Chu: 0.5)."""
    max_grad_norm: float = 40.0
    """Global gradient-norm clip (Chu: 40; 0 = off)."""
    reward_norm: float = 1000.0
    """Rewards are divided by this before learning (Chu: 800 for IA2C, 5000 for NeurComm, on his reward
    without C). liu2024 already divides by C = 15, but its catchup gap starts 3-4 h* away and the
    training-only collision cost-to-go is large: /1000 keeps the returns O(1-10), which the value head
    can reach; /50 drove the LSTM's cell state into saturation on the easy test setting."""
    reward_clip: Union[float, None] = None
    """Clip the normalised rewards to ±this (``None`` = no clip, Chu's -1)."""
    rms_alpha: float = 0.99
    """RMSprop smoothing (Chu: 0.99)."""
    rms_eps: float = 1e-5
    """RMSprop ε (Chu: 1e-5)."""
    n_fc: int = 64
    """Width of each input encoder (Chu: 64)."""
    n_lstm: int = 64
    """LSTM hidden size (Chu: 64)."""
    action_type: str = "discrete"
    """``discrete``: a categorical policy over OVM gains (α, β) ∈ gain_values² (needs ``env.gain_action``);
    ``continuous``: a Gaussian policy on the env's Box action (the liu2024 acceleration)."""
    gain_values: list[float] = field(default_factory=lambda: [0.0, 0.5])
    """The values each of α and β can take in the discrete action set (Chu: {0, 0.5})."""
    share_parameters: Union[bool, None] = None
    """One network for every agent; ``None`` = the algorithm's default (ia2c, neurcomm: shared;
    consenet: per agent, which consensus needs)."""
    fingerprints: bool = True
    """Feed the neighbours' last policies into each agent's network (Chu's fingerprints)."""
    log_std_init: float = -0.5
    """Initial log std of the Gaussian policy (continuous, in [-1, 1] action units)."""
    log_interval: int = 10
    """Updates between two logger (TensorBoard) dumps."""
    normalize_advantage: bool = False
    """Standardise the advantages per agent over each batch (PPO's habit, not in Chu et al.)."""
    device: str = "cpu"
    """Torch device."""

    def validate(self, cfg: Any) -> None:
        """ValueError (one line) for a setting the learner cannot run with; ``cfg`` is the TrainConfig."""
        if self.action_type not in ACTION_TYPES:
            raise ValueError(f"a2c.action_type={self.action_type!r} is not known; allowed: {', '.join(ACTION_TYPES)}")
        for name in ("n_steps", "learning_rate", "reward_norm", "n_fc", "n_lstm", "log_interval"):
            if getattr(self, name) <= 0:
                raise ValueError(f"a2c.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.spatial_discount <= 1.0:
            raise ValueError("a2c.gamma and a2c.spatial_discount must be in [0, 1]")
        if self.entropy_coef < 0 or self.value_coef < 0 or self.max_grad_norm < 0:
            raise ValueError("a2c.entropy_coef, value_coef and max_grad_norm must be >= 0")
        if learner(cfg.algo).consensus and self.share_parameters:
            raise ValueError(f"{cfg.algo} averages per-agent critics: a2c.share_parameters must be false or null")
        if self.action_type == "discrete":
            if not cfg.env.gain_action:
                raise ValueError("a2c.action_type=discrete picks OVM gains: set env.gain_action=true "
                                 "(or a2c.action_type=continuous)")
            if not self.gain_values:
                raise ValueError("a2c.gain_values needs at least one value")
        if cfg.warm_start.enabled:
            raise ValueError(f"warm_start is for {'/'.join(names(warm_start=True))}; {cfg.algo} has none: "
                             "set warm_start.controller=null")
