"""Typed training configuration: YAML files load into these dataclasses (no ``eval()``).

Every algorithm has a default file shipped with the package, ``sb3_cacc/configs/{algo}.yaml``,
holding the *complete* configuration. :func:`load_train_config` starts from it, merges a user
file (any subset of the same keys) over it, then applies dotted ``key=value`` overrides::

    cfg = load_train_config("damarl", "my.yml", {"env.n_vehicles": "3", "learner.batch_size": "64"})

Dotted-key convention (the same for ``--set`` on the command line and for the tuner):

- ``timesteps``, ``seed``, ``n_platoons``, ... : top-level :class:`TrainConfig` fields;
- ``env.<field>``: an :class:`EnvSettings` field (``env.scenario=slowdown``, ``env.delay=0.5,0.3``);
- ``env.overrides.<preset field>``: a :class:`~sb3_cacc.envs.config.Preset` field
  (``env.overrides.w3=-0.5``, ``env.overrides.horizon=100``). This is the canonical spelling;
  ``env.<preset field>`` is accepted as a shorthand and stored under ``env.overrides``;
- ``learner.<field>``: a :class:`LearnerConfig` field (``learner.net_arch=[64,64]``);
  ``learner.policy_kwargs.<key>`` sets one entry of the free-form ``policy_kwargs`` mapping,
  ``learner.algo_kwargs.<key>`` one keyword of an SB3 learner's constructor;
- ``warm_start.<field>``: a :class:`WarmStartConfig` field (``warm_start.controller=predictive``);
  ``warm_start.controller_kwargs.<gain>`` sets one of the teacher's gains.

Values given as strings are parsed as YAML (``"64"`` → 64, ``"[16]"`` → [16], ``"null"`` →
None, ``"true"`` → True); other values are used as they are. An unknown key raises
:class:`ValueError` naming the closest valid keys; a value of the wrong type raises
:class:`ValueError` naming the key and the expected type.

All step counts in :class:`TrainConfig` and :class:`LearnerConfig` (``timesteps``,
``eval_freq``, ``checkpoint_freq``, ``learning_starts``, ``buffer_size``) are **platoon steps**:
one step of one platoon, all its vehicles together (the paper's "1M steps"), however many agents
and platoons there are. ``train_freq`` and ``gradient_steps`` keep SB3's meaning (calls of the
VecEnv's ``step``, gradient steps per rollout).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import inspect
import math
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Union

import yaml

from .common.acceleration import COMPILE_SETTINGS, compiles_updates
from .common.noise import DEFAULT_NOISE_TYPE, NOISE_TYPES
from .controllers import CONTROLLERS, make_controller
from .envs.config import (PRESETS, RANDOMIZE_KEYS, RENAMED_DELAY_FIELDS, RENAMED_PRESET_FIELDS, REWARD_FIELDS,
                          SCENARIOS, Preset, derived_max_delay, heterogeneous_setting, renamed_keys, resolve_config,
                          warn_renamed)
from .matd3.algo import CRITIC_ACTIONS, MATD3
from .matd3.policies import AttentionPolicy
from .nc.config import A2CConfig
from .registry import ALGOS, DEFAULT_ALGO, learner, names, or_list
from .sb3_algos import check_algo_kwargs, resolve_policy_kwargs

LR_SCHEDULES: tuple[str, ...] = ("constant", "linear")
PRESET_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Preset) if f.name != "name")

Delay = Union[float, list[float], None]


@dataclass
class EnvSettings:
    """The environment a run trains on: the keywords of :func:`sb3_cacc.envs.make_vec_env`."""

    scenario: str = "catchup"
    """``catchup`` or ``slowdown`` (docs/spec.md §4)."""
    n_vehicles: int = 8
    """Controlled vehicles (agents) per platoon."""
    preset: str = "liu2024"
    """``liu2024`` (the paper) or ``chu2020`` (Chu et al.'s code)."""
    delay: Delay = None
    """Action delay τ in seconds, one number or one per vehicle; ``None`` = the preset's (0.5 s / 0)."""
    sensor_delay: Delay = 0.0
    """Sensor delay in seconds (own features), scalar or per vehicle."""
    comm_delay: Delay = 0.0
    """V2V communication delay in seconds (neighbour tokens), scalar or per vehicle."""
    delay_aware: bool = True
    """Put each vehicle's pending commands into its observation token (docs/spec.md §7)."""
    ovm_filter: bool = False
    """Actions are ``(α, β, û)`` through the OVM filter (docs/spec.md §8)."""
    gain_action: bool = False
    """Actions are the OVM gains ``(α, β)``, executed as ``u'(α, β)`` (Chu et al.'s control; not with ovm_filter)."""
    predictive_gain_action: bool = False
    """Actions are the gains ``(k_p, k_d, k_a, k_v)`` of the delay-compensating CACC law, executed on
    the predicted state (our extension, not the paper's; no filter): docs/learner.md."""
    predictive_gain_box: str = "generic"
    """The gains' box of the predictive gain action: ``generic`` (linear, fixed before any tuning),
    ``wide`` (the classical tuner's search space, ``k_p`` and ``k_d`` log-scaled) or ``closing``
    (``wide`` with ``k_p >= 0.2``)."""
    alpha_range: tuple[float, float] = (0.0, 1.0)
    """Range of the OVM gain α the filter's action maps to."""
    beta_range: tuple[float, float] = (0.0, 1.0)
    """Range of the OVM gain β the filter's action maps to."""
    reward_shaping: Union[bool, None] = None
    """Training-only safety shaping; ``None`` = the preset's (off for liu2024)."""
    collision_cost_to_go: bool = True
    """Training only: a collision costs the discounted value of the frozen platoon until the
    horizon (``-G/C`` per step, discounted by the learner's γ), so crashing never pays; off, a
    crash costs ``-G/C`` once and an early crash can be the best return. Evaluations never use it."""
    comm_range: int = 1
    """Neighbours on each side whose tokens an agent receives."""
    max_delay: Union[float, None] = None
    """Longest delay (s) the observation holds: pending commands padded to it with validity masks,
    one observation width for every delay up to it (issue 14); ``None`` = the width follows the delay.
    The env holds it in steps, ``PlatoonConfig.max_delay_steps``."""
    delay_aware_filter: bool = False
    """The OVM filter compares its candidates on the state predicted at execution time (issue 14)."""
    randomize: Union[dict[str, Any], None] = None
    """Per-episode draws, e.g. ``{n_vehicles: [3, 16], scenarios: [catchup, slowdown], delay: [0, 1.0],
    sensor_delay: [0, 0.2], comm_delay: [0, 0.2], heterogeneous: true}`` (delays in s, keyed like the
    delay fields above; training only)."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """Preset fields to override (``w1``, ``w2``, ``w3``, ``reward_divisor``, ``horizon``, ...). The old
    name ``reward_scale`` of ``reward_divisor`` still works, with a DeprecationWarning."""

    def __post_init__(self) -> None:
        if isinstance(self.overrides, dict):  # validate() names a wrong type
            self.overrides = renamed_keys(self.overrides, RENAMED_PRESET_FIELDS, "env.overrides.")

    def env_kwargs(self) -> dict[str, Any]:
        """Keywords for :func:`sb3_cacc.envs.make_vec_env` / :func:`sb3_cacc.evaluation.evaluate`."""
        kwargs = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "overrides"}
        for key in ("alpha_range", "beta_range"):
            kwargs[key] = tuple(kwargs[key])
        kwargs.update(self.overrides)
        return kwargs

    def validate(self) -> None:
        """Raise ValueError (one line, naming the setting) if the environment cannot be built."""
        resolve_config(**self.env_kwargs())

    def scored(self) -> "EnvSettings":
        """A copy with the preset's own reward, what R̄ (docs/spec.md §10) is measured with: no reward
        overrides (``w1..w3``, ``reward_divisor``, ``collision_reward``), no shaping, no collision
        cost-to-go (:func:`~sb3_cacc.envs.config.scoring_env_kwargs`, the one rule), and one fixed
        setting: a randomised run's base setting (its slot count ``N_max``, the configured delays, the
        ``max_delay`` its drawn delays gave the observation)."""
        return dataclasses.replace(self, reward_shaping=False, collision_cost_to_go=False, randomize=None,
                                   max_delay=derived_max_delay(self.env_kwargs()),
                                   overrides={k: v for k, v in self.overrides.items() if k not in REWARD_FIELDS})

    def effective_delay(self) -> float | list[float]:
        """The action delay in seconds: ``delay``, or the preset's when it is ``None``."""
        return self.delay if self.delay is not None else float(PRESETS[self.preset].delay)

    def describe(self, setting: bool = True) -> str:
        """One line for table captions: ``catchup, N = 8, delay 0.5 s, preset liu2024`` (without
        the scenario and size with ``setting=False``, for tables that span several)."""
        delay = self.effective_delay()
        text = ",".join(f"{d:g}" for d in delay) if isinstance(delay, list) else f"{delay:g}"
        extra = "".join(f", {k}={v}" for k, v in self.overrides.items())
        conditions = f"delay {text} s, preset {self.preset}{extra}"
        return f"{self.scenario}, N = {self.n_vehicles}, {conditions}" if setting else conditions

    @classmethod
    def from_platoon_config(cls, config: dict[str, Any]) -> "EnvSettings":
        """Settings that rebuild the env described by ``PlatoonConfig.to_dict()`` (a model's metadata).

        The preset is stored by name plus the fields that differ from the named preset; delays
        come back in seconds, as one number when every vehicle has the same. Metadata written
        before issue 28's renames (``reward_scale``, ``max_delay`` in steps, the delays' ``action``,
        ``sensor``, ``comm``) reads the same.
        """
        preset_dict = renamed_keys(config["preset"], RENAMED_PRESET_FIELDS, warn=False)
        name = preset_dict.pop("name")
        base = PRESETS.get(name, Preset(name=name))
        overrides = {}
        for key, value in preset_dict.items():
            if key in PRESET_FIELDS and _plain(getattr(base, key)) != _plain(value):
                overrides[key] = tuple(value) if isinstance(value, list) else value
        dt = float(preset_dict.get("dt", base.dt))
        delays = renamed_keys(config.get("delays") or {}, RENAMED_DELAY_FIELDS, warn=False)
        max_steps = config.get("max_delay_steps", config.get("max_delay"))

        def seconds(steps: Any) -> Delay:
            steps = list(steps or [0])
            values = [round(s * dt, 10) for s in steps]
            return values[0] if len(set(values)) == 1 else values

        return cls(
            scenario=config["scenario"], n_vehicles=int(config["n_vehicles"]), preset=name,
            delay=seconds(delays.get("delay_steps")), sensor_delay=seconds(delays.get("sensor_delay_steps")),
            comm_delay=seconds(delays.get("comm_delay_steps")), delay_aware=bool(config.get("delay_aware", True)),
            ovm_filter=bool(config.get("ovm_filter", False)), gain_action=bool(config.get("gain_action", False)),
            predictive_gain_action=bool(config.get("predictive_gain_action", False)),
            predictive_gain_box=str(config.get("predictive_gain_box", "generic")),
            alpha_range=tuple(config.get("alpha_range", (0.0, 1.0))),
            beta_range=tuple(config.get("beta_range", (0.0, 1.0))),
            reward_shaping=config.get("reward_shaping"), comm_range=int(config.get("comm_range", 1)),
            collision_cost_to_go=bool(overrides.pop("collision_cost_to_go", False)), overrides=overrides,
            max_delay=None if max_steps is None else round(int(max_steps) * dt, 10),
            delay_aware_filter=bool(config.get("delay_aware_filter", False)),
            randomize=_randomize_seconds(config.get("randomize"), dt),
        )


def _randomize_seconds(randomize: dict[str, Any] | None, dt: float) -> dict[str, Any] | None:
    """``PlatoonConfig.randomize`` (steps; the old field names too) as the ``randomize`` keyword (seconds)."""
    if not randomize:
        return None
    randomize = renamed_keys(randomize, RENAMED_DELAY_FIELDS, warn=False)
    out: dict[str, Any] = {"heterogeneous": heterogeneous_setting(randomize.get("heterogeneous", True))}
    if randomize.get("n_vehicles") is not None:
        out["n_vehicles"] = [int(x) for x in randomize["n_vehicles"]]
    if randomize.get("scenarios") is not None:
        out["scenarios"] = list(randomize["scenarios"])
    for key in ("delay", "sensor_delay", "comm_delay"):
        if randomize.get(f"{key}_steps") is not None:
            out[key] = [round(int(x) * dt, 10) for x in randomize[f"{key}_steps"]]
    return out


_MATD3_DEFAULTS: dict[str, Any] = {name: p.default for name, p in inspect.signature(MATD3.__init__).parameters.items()
                                   if p.default is not inspect.Parameter.empty}


def _learner_default(name: str) -> Any:
    """:class:`~sb3_cacc.MATD3`'s default of its argument ``name``: the one source of the learner
    defaults. ``sb3_cacc/configs/damarl.yaml`` lists the same values (``tests/test_defaults.py``)."""
    return _MATD3_DEFAULTS[name]


@dataclass
class LearnerConfig:
    """Hyperparameters of the learner (TD3-family fields; SB3 learners also take ``algo_kwargs``).
    Step counts are platoon steps. The defaults are :class:`~sb3_cacc.MATD3`'s (read from its
    signature): the damarl learner, which ``sb3_cacc/configs/damarl.yaml`` spells out; every
    shipped config lists the fields its learner uses."""

    policy: str = "AttentionPolicy"
    """Policy class name (DAMARL's ``AttentionPolicy``; ``MlpPolicy`` for maddpg and td3)."""
    learning_rate: float = _learner_default("learning_rate")
    """The actor's learning rate (paper: 5e-4). For the SB3 learners the one rate of all networks."""
    critic_learning_rate: Union[float, None] = _learner_default("critic_learning_rate")
    """The critics' learning rate (paper: 2.5e-4); ``None`` = ``learning_rate``. The SB3 learners need ``None``."""
    lr_schedule: str = "constant"
    """``constant``, or ``linear``: both learning rates fall linearly to 0 over the run (SB3 zoo's ``lin_``)."""
    buffer_size: int = _learner_default("buffer_size")
    """Replay buffer capacity in platoon steps (each holds every agent's transition)."""
    learning_starts: int = _learner_default("learning_starts")
    """Platoon steps of uniform random actions before learning starts."""
    batch_size: int = _learner_default("batch_size")
    """Minibatch size (transitions; for the multi-agent learners, platoon transitions)."""
    gamma: float = _learner_default("gamma")
    """Discount factor (paper: 0.99)."""
    tau: float = _learner_default("tau")
    """Polyak coefficient of the target networks."""
    noise_type: str = DEFAULT_NOISE_TYPE
    """Exploration noise: ``normal``, ``ornstein-uhlenbeck`` or ``none`` (:mod:`sb3_cacc.common.noise`).
    ``none`` (or ``noise_std: 0``) explores with no noise for every learner (for damarl/maddpg it
    did not before 2026-12-24: MATD3's default Gaussian noise of std 0.1 replaced it, CHANGELOG)."""
    noise_std: float = _learner_default("exploration_noise")
    """Exploration noise std as a fraction of each action's half-range."""
    policy_delay: int = _learner_default("policy_delay")
    """Critic updates per actor update (TD3; 1 for DDPG-style)."""
    target_policy_noise: float = _learner_default("target_policy_noise")
    """Std of the target policy smoothing noise (TD3; 0 disables it)."""
    target_noise_clip: float = _learner_default("target_noise_clip")
    """Clip of the target policy smoothing noise."""
    train_freq: int = _learner_default("train_freq")
    """Update the model every ``train_freq`` calls of the VecEnv's ``step`` (SB3's meaning)."""
    gradient_steps: int = _learner_default("gradient_steps")
    """Gradient steps per update (SB3's meaning; -1 = as many as steps collected)."""
    net_arch: Union[list[int], dict[str, list[int]], None] = field(
        default_factory=lambda: copy.deepcopy(AttentionPolicy.default_net_arch))
    """Hidden layers: one list for actor and critics, or ``{pi: [...], qf: [...]}``; for damarl
    ``pi`` is the head after the attention extractor. ``None`` = the policy's default."""
    share_parameters: bool = _learner_default("share_parameters")
    """One actor for every agent (the shared policy); false = one set per agent (multi-agent only)."""
    critic_action: str = _learner_default("critic_action")
    """What the centralized critics value (damarl/maddpg): ``proposal`` (the policy's action) or
    ``executed`` (the command the env executes, through a differentiable OVM filter)."""
    n_steps: Union[int, str] = _learner_default("n_steps")
    """n-step returns; ``auto`` = the largest action delay in steps + 1 (1 without a delay)."""
    reward_scale: float = _learner_default("reward_scale")
    """Factor on the rewards the learner trains on (damarl/maddpg; no metric changes; paper: 1)."""
    actor_reg: float = _learner_default("actor_reg")
    """Weight of the L2 penalty on the actor's pre-tanh output (anti-saturation; damarl/maddpg; paper: 0)."""
    normalize_targets: bool = _learner_default("normalize_targets")
    """damarl/maddpg: divide each agent's TD error in the critic loss by the running std of its TD
    targets (per-agent target normalisation, PopArt's statistics; issue 27, docs/experiments.md P4)."""
    actor_objective: str = _learner_default("actor_objective")
    """damarl/maddpg: ``own`` (the actor ascends ``mean_i Q_i``, the others' actions from the buffer),
    ``normalized`` (``mean_i Q_i / σ_i``, with ``normalize_targets``) or ``platoon`` (``mean_i Q_i``
    with every agent's action from the actor: the centralised policy gradient, FACMAC's)."""
    actor_learning_starts: int = _learner_default("actor_learning_starts")
    """damarl/maddpg: platoon steps before the actor's first update; until then (from
    ``learning_starts``) critic-only updates, a critic warm-up (issue 27, docs/experiments.md P17)."""
    compile_updates: Union[bool, str] = _learner_default("compile_updates")
    """damarl/maddpg: the update's TD targets and losses through ``torch.compile`` (~1.3-1.5x the
    gradient steps/s on CPU after ~30-60 s of compilation; needs a C++ compiler); the same update up
    to rounding. ``auto`` (the default): compiled for runs of at least ``AUTO_COMPILE_STEPS`` (100k)
    platoon steps on a CPU with a C++ compiler, eager otherwise; true / false force it."""
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra keywords for the policy class (plain YAML values only; for SB3 learners
    ``features_extractor_class``, ``activation_fn`` and ``optimizer_class`` by name, e.g.
    ``AttentionExtractor``, ``Tanh``)."""
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    """SB3 learners only: more keywords of the algorithm's constructor, checked against its
    signature (``n_steps``, ``n_epochs``, ``gae_lambda``, ``clip_range``, ``ent_coef``, ...)."""
    device: str = _learner_default("device")
    """Torch device: ``auto``, ``cpu``, ``cuda``."""


@dataclass
class WarmStartConfig:
    """Optional warm start from a classical controller before learning (:mod:`sb3_cacc.warm_start`):
    demonstrations in the replay buffer, behaviour cloning of the actor, a critic warm-up.
    Off unless ``controller`` is set; damarl/maddpg only. Step counts are platoon steps."""

    controller: Union[str, None] = None
    """Teacher (a name of :data:`sb3_cacc.controllers.CONTROLLERS`): ``predictive`` (delay-compensating
    CACC), ``linear`` or ``ovm``; ``None`` = no warm start."""
    controller_kwargs: dict[str, Any] = field(default_factory=dict)
    """The teacher's gains (``k_p``, ``k_d``, ``k_a``, ``k_v``, ``alpha``, ``beta``, ...)."""
    steps: int = 20_000
    """Platoon steps of teacher demonstrations stored in the replay buffer."""
    noise_std: float = 0.1
    """Gaussian noise on the teacher's actions while demonstrating ([-1, 1] units)."""
    actor_steps: int = 2_000
    """Behaviour-cloning gradient steps of the actor."""
    critic_steps: int = 2_000
    """Critic-only TD3 gradient steps with the cloned actor held fixed."""
    learning_rate: float = 1e-3
    """Adam step size of behaviour cloning."""
    q_weight: Union[float, None] = None
    """Keep the teacher in the actor loss while learning: ``-q_weight · Q/mean|Q| + ‖μ − teacher‖²``
    (TD3+BC's form; 2.5 there). ``None`` = MATD3's own actor loss after the warm start."""

    @property
    def enabled(self) -> bool:
        return self.controller is not None


@dataclass
class TrainConfig:
    """One training run, completely: what ``config.yml`` of a run folder holds."""

    algo: str = DEFAULT_ALGO
    """``damarl``, ``maddpg``, an SB3 learner (``td3``, ``ppo``, ``a2c``, ``sac``, ``ddpg``, ``tqc``,
    ``recurrent_ppo``) or one of the networked A2C family (see :data:`ALGOS`, :mod:`sb3_cacc.registry`)."""
    env: EnvSettings = field(default_factory=EnvSettings)
    """The training environment."""
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    """The learner's hyperparameters."""
    warm_start: WarmStartConfig = field(default_factory=WarmStartConfig)
    """Optional warm start from a classical controller (off by default)."""
    a2c: A2CConfig = field(default_factory=A2CConfig)
    """Hyperparameters of ia2c / consenet / neurcomm (:mod:`sb3_cacc.nc`); the others ignore them."""
    timesteps: int = 1_000_000
    """Training length in platoon steps (paper: 1M)."""
    seed: int = 0
    """Seed of the model, the exploration noise and the training platoons (platoon p: seed + p)."""
    n_platoons: int = 8
    """Platoons simulated side by side during training."""
    eval_freq: int = 50_000
    """Evaluate every this many platoon steps (0 = never during training)."""
    eval_episodes: int = 10
    """Episodes per periodic evaluation."""
    eval_seed: int = 1_000_000
    """Seed of the evaluation episodes (episode e uses eval_seed + e; disjoint from training)."""
    checkpoint_freq: int = 100_000
    """Save a checkpoint (model + replay buffer) every this many platoon steps (0 = only at the end)."""
    log_freq: int = 1_000
    """Write the learner's scalars (TensorBoard, ``diagnostics.csv``) every this many platoon steps (0 = never)."""
    checkpoint_keep: int = 3
    """Model checkpoints kept in ``checkpoints/`` (the newest; 0 = keep all). The replay buffer is kept for the
    latest only."""
    final_eval_episodes: int = 50
    """Episodes of the final evaluation written to ``final_eval.json`` (0 = skip)."""
    init_model: str | None = None
    """Fine-tuning: start from this saved model's weights and optimizer state (a ``.zip`` of the same
    algo and the same observation and action spaces, e.g. a checkpoint of another run) instead of a
    fresh network; the replay buffer starts empty and the step counters at 0. Like rl-zoo3's
    ``--trained-agent``."""

    def compiles_updates(self) -> bool:
        """Whether this run's update runs through ``torch.compile`` (damarl/maddpg: ``compile_updates``
        true, or ``auto`` for a run of ``timesteps`` on a CPU with a C++ compiler)."""
        if learner(self.algo).family != "matd3":
            return False
        from stable_baselines3.common.utils import get_device  # torch: only when asked

        return compiles_updates(self.learner.compile_updates, self.timesteps, get_device(self.learner.device))

    def to_dict(self) -> dict[str, Any]:
        """Plain YAML/JSON-able dict (tuples become lists)."""
        return _plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        """Build and validate a config from a complete or partial dict (missing keys: dataclass defaults)."""
        cfg = _build(cls, data, "")
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """Raise ValueError with a one-line message for any invalid setting."""
        spec = learner(self.algo)  # a one-line ValueError for an unknown name
        self.env.validate()
        check_seed(self.seed, "seed (--seed)")
        check_seed(self.eval_seed, "eval_seed")
        for section, prefix in ((self, ""), (self.learner, "learner."), (self.warm_start, "warm_start."),
                                (self.a2c, "a2c.")):
            _check_finite(section, prefix)
        for name in ("timesteps", "n_platoons"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("eval_freq", "eval_episodes", "checkpoint_freq", "checkpoint_keep", "final_eval_episodes",
                     "log_freq"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.eval_freq and not self.eval_episodes:
            raise ValueError("eval_episodes must be >= 1 when eval_freq > 0")
        lr = self.learner
        if lr.noise_type not in NOISE_TYPES:
            raise ValueError(f"learner.noise_type={lr.noise_type!r} is not known; allowed: {', '.join(NOISE_TYPES)}")
        for name in ("learning_rate", "batch_size", "buffer_size", "train_freq", "policy_delay"):
            if getattr(lr, name) <= 0:
                raise ValueError(f"learner.{name} must be > 0, got {getattr(lr, name)}")
        if lr.critic_learning_rate is not None and lr.critic_learning_rate <= 0:
            raise ValueError(f"learner.critic_learning_rate must be > 0, got {lr.critic_learning_rate}")
        if not 0.0 <= lr.gamma <= 1.0 or not 0.0 < lr.tau <= 1.0:
            raise ValueError(f"need 0 <= learner.gamma <= 1 and 0 < learner.tau <= 1, got {lr.gamma}, {lr.tau}")
        if lr.learning_starts < 0 or lr.noise_std < 0 or lr.gradient_steps < -1 or lr.gradient_steps == 0:
            raise ValueError("learner.learning_starts and noise_std must be >= 0, gradient_steps >= 1 or -1")
        if lr.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"learner.lr_schedule={lr.lr_schedule!r} is not known; allowed: {', '.join(LR_SCHEDULES)}")
        if lr.critic_action not in CRITIC_ACTIONS:
            raise ValueError(f"learner.critic_action={lr.critic_action!r} is not known; allowed: "
                             f"{', '.join(CRITIC_ACTIONS)}")
        if lr.compile_updates not in COMPILE_SETTINGS:
            raise ValueError(f"learner.compile_updates must be true, false or auto, got {lr.compile_updates!r}")
        if lr.n_steps != "auto" and (isinstance(lr.n_steps, str) or lr.n_steps < 1):
            raise ValueError(f"learner.n_steps must be an integer >= 1 or auto, got {lr.n_steps!r}")
        if not lr.reward_scale > 0 or lr.actor_reg < 0:
            raise ValueError(f"need learner.reward_scale > 0 and learner.actor_reg >= 0, got {lr.reward_scale}, "
                             f"{lr.actor_reg}")
        if spec.family == "sb3":
            self._validate_sb3()
        elif lr.algo_kwargs:
            raise ValueError(f"learner.algo_kwargs is for the SB3 learners; {self.algo} takes its settings as "
                             "learner fields")
        if spec.family == "nc":
            self.a2c.validate(self)
        ws = self.warm_start
        if self.init_model is not None and ws.enabled:
            raise ValueError("init_model and warm_start both set the starting policy: set one of them "
                             "(warm_start.controller=null or init_model=null)")
        if ws.enabled:
            if ws.controller not in CONTROLLERS:
                raise ValueError(f"warm_start.controller={ws.controller!r} is not known; allowed values: "
                                 f"{', '.join(CONTROLLERS)} (or null for no warm start)")
            if not spec.warm_start:
                raise ValueError(f"warm_start needs a multi-agent learner: use algo {or_list(names(warm_start=True))}, "
                                 "or set warm_start.controller=null")
            check_warm_start_budget(ws.steps, ws.actor_steps, ws.critic_steps, ws.noise_std, ws.learning_rate,
                                    ws.q_weight)
            try:
                make_controller(ws.controller, **ws.controller_kwargs)
            except ValueError as exc:
                raise ValueError(f"warm_start.controller_kwargs: {exc}") from None

    def _validate_sb3(self) -> None:
        lr, algo = self.learner, self.algo
        if (lr.critic_action, lr.reward_scale, lr.actor_reg, lr.compile_updates is True, lr.normalize_targets,
                lr.actor_objective, lr.actor_learning_starts) != ("proposal", 1.0, 0.0, False, False, "own", 0):
            raise ValueError(f"{algo} (SB3's) has no critic_action, reward_scale, actor_reg, compile_updates, "
                             "normalize_targets, actor_objective or actor_learning_starts: set "
                             "learner.critic_action=proposal, reward_scale=1, actor_reg=0, compile_updates=false, "
                             "normalize_targets=false, actor_objective=own, actor_learning_starts=0")
        if lr.critic_learning_rate not in (None, lr.learning_rate):
            raise ValueError(f"{algo} has one learning rate for actor and critic: "
                             "set learner.critic_learning_rate=null")
        if not lr.share_parameters:
            raise ValueError(f"{algo} always shares one policy across agents: learner.share_parameters must be true")
        if learner(algo).on_policy and lr.n_steps != 1:
            raise ValueError(f"learner.n_steps (n-step returns) is for off-policy learners; {algo}'s rollout length "
                             "is learner.algo_kwargs.n_steps (set learner.n_steps=1)")
        check_algo_kwargs(algo, lr.algo_kwargs)
        resolve_policy_kwargs(lr.policy_kwargs)


def check_warm_start_budget(steps: int, actor_steps: int, critic_steps: int, noise_std: float,
                            learning_rate: float, q_weight: float | None) -> None:
    """ValueError unless the warm start's budget is usable (the config's and
    :func:`sb3_cacc.warm_start.warm_start`'s check)."""
    if steps < 1 or actor_steps < 0 or critic_steps < 0 or noise_std < 0 or learning_rate <= 0 \
            or (q_weight is not None and q_weight < 0):
        raise ValueError("warm_start needs steps >= 1, actor_steps, critic_steps, noise_std >= 0, "
                         "learning_rate > 0 and q_weight >= 0 or null")


_SHORTHAND = frozenset(PRESET_FIELDS) - {f.name for f in dataclasses.fields(EnvSettings)}
"""Preset fields that ``env.<field>`` may name directly (``delay`` and ``reward_shaping`` are
:class:`EnvSettings` fields themselves)."""


# -- loading -----------------------------------------------------------------------------

def _shipped_config(name: str) -> Path:
    """``sb3_cacc/configs/{name}.yaml`` in the installed package."""
    # one name per joinpath: Python 3.10's Traversable.joinpath takes one
    return Path(str(resources.files("sb3_cacc").joinpath("configs").joinpath(f"{name}.yaml")))


def default_config_path(algo: str) -> Path:
    """The shipped default YAML of ``algo`` (``sb3_cacc/configs/{algo}.yaml``)."""
    return _shipped_config(learner(algo).config)


def config_file_path(config_file: str | Path) -> Path:
    """The file of ``--config``: a path (relative to the working directory), or else the name of a
    config shipped in ``sb3_cacc/configs/`` (``damarl_paper`` or ``damarl_paper.yaml``: the paper's
    hyperparameters), so that it works wherever the package is installed. A path that exists wins."""
    path = Path(config_file)
    if path.is_file() or len(path.parts) != 1:
        return path
    shipped = _shipped_config(path.name.removesuffix(".yaml"))
    return shipped if shipped.is_file() else path


def read_yaml(path: str | Path) -> dict[str, Any]:
    """A YAML mapping from ``path`` (safe loader); ValueError/FileNotFoundError with one line otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ValueError(f"{path} is not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a YAML mapping of config keys, got {type(data).__name__}")
    return data


def load_train_config(algo: str, config_file: str | Path | None = None,
                      overrides: dict[str, Any] | None = None) -> TrainConfig:
    """The resolved :class:`TrainConfig` of ``algo``: shipped default < ``config_file`` < ``overrides``.

    :param algo: a name of :data:`ALGOS`; picks ``sb3_cacc/configs/{algo}.yaml``.
    :param config_file: optional YAML with any subset of the keys (nested like ``config.yml``);
        an ``algo`` key in it must agree with ``algo``. A path, or the name of a shipped config
        (:func:`config_file_path`: ``damarl_paper``).
    :param overrides: dotted keys to values (see the module docstring), e.g.
        ``{"env.n_vehicles": "3", "learner.batch_size": 64, "env.overrides.w3": "-0.5"}``;
        string values are parsed as YAML.
    :raises ValueError: unknown algo, unknown key (with close matches), wrong type, invalid value.
    :raises FileNotFoundError: ``config_file`` does not exist.
    """
    data = read_yaml(default_config_path(algo))
    if config_file is not None:
        user = read_yaml(config_file_path(config_file))
        if "algo" in user and user["algo"] != algo:
            raise ValueError(f"{config_file} is a config for algo={user['algo']!r}, not {algo!r}")
        _check_keys(user, "")
        data = _merge(data, _renamed_env_keys(user))
    data["algo"] = algo
    for key, value in (overrides or {}).items():
        set_dotted(data, key, parse_value(value))
    return TrainConfig.from_dict(data)


def _renamed_env_keys(data: dict[str, Any]) -> dict[str, Any]:
    """A user config with the old names of preset fields (``env.reward_scale``, ``env.overrides.reward_scale``)
    under their new ones in ``env.overrides``, before it is merged over a shipped config that has the new
    (:func:`_check_keys` warned about them)."""
    env = data.get("env")
    if not isinstance(env, dict) or not isinstance(env.get("overrides", {}), dict) \
            or not set(RENAMED_PRESET_FIELDS) & (set(env) | set(env.get("overrides") or {})):
        return data
    env = dict(env)
    overrides = dict(env.pop("overrides", None) or {})
    overrides.update({key: env.pop(key) for key in [k for k in env if k in RENAMED_PRESET_FIELDS]})
    env["overrides"] = renamed_keys(overrides, RENAMED_PRESET_FIELDS, "env.overrides.", warn=False)
    return dict(data, env=env)


def apply_env_overrides(settings: EnvSettings, overrides: dict[str, Any] | None) -> EnvSettings:
    """A validated copy of ``settings`` with dotted overrides applied (keys as for
    :func:`load_train_config`, the ``env.`` prefix optional: ``horizon=100``, ``env.delay=0.2``)."""
    data = {"env": _plain(dataclasses.asdict(settings))}
    for key, value in (overrides or {}).items():
        set_dotted(data, key if key.startswith("env.") else f"env.{key}", parse_value(value))
    out = _build(EnvSettings, data["env"], "env.")
    out.validate()
    return out


def evaluation_settings(base: EnvSettings, scenario: str | None = None, n_vehicles: int | None = None,
                        delay: Delay = None, preset: str | None = None,
                        overrides: dict[str, Any] | None = None) -> EnvSettings:
    """The settings an evaluation runs in: ``base`` (a model's training env, already
    :meth:`~EnvSettings.scored`, or a controller's default) with the given changes, validated.

    A model trained with per-vehicle delays cannot guess them for another platoon size: changing
    ``n_vehicles`` then needs the new per-vehicle ``delay`` (or ``sensor_delay``/``comm_delay``
    in ``overrides``); a ``ValueError`` says which. Training-only shaping stays off.
    """
    changes: dict[str, Any] = {k: v for k, v in (("scenario", scenario), ("preset", preset),
                                                  ("n_vehicles", n_vehicles), ("delay", delay)) if v is not None}
    changes.update(overrides or {})
    if n_vehicles is not None and n_vehicles != base.n_vehicles:
        for key, flag in (("delay", "--delay"), ("sensor_delay", "--set sensor_delay=..."),
                          ("comm_delay", "--set comm_delay=...")):
            if isinstance(getattr(base, key), list) and key not in changes:
                what = "delays" if key == "delay" else key
                raise ValueError(f"the model was trained with per-vehicle {what} {getattr(base, key)}; give "
                                 f"{flag} for {n_vehicles} vehicles")
    settings = apply_env_overrides(base, changes)
    settings.reward_shaping = False
    return settings


def parse_value(value: Any) -> Any:
    """A ``--set`` value: strings are parsed as YAML (``"1e-3"`` too); anything else is kept."""
    if not isinstance(value, str):
        return value
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError:
        return value
    if isinstance(parsed, str):
        try:
            return float(parsed) if any(c in parsed.lower() for c in ".e") and "," not in parsed else parsed
        except ValueError:
            return parsed
    return parsed


SEED_MAX = 2**32 - 1
"""The largest seed numpy's generators take (``default_rng``, SB3's ``set_random_seed``)."""


def check_seed(value: Any, name: str = "seed") -> int:
    """``value`` if it is a seed numpy takes (an integer in ``[0, 2**32 - 1]``), else ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= SEED_MAX:
        raise ValueError(f"{name} must be an integer in [0, 2**32 - 1] (numpy's seed range), got {value!r}")
    return value


def _check_finite(section: Any, prefix: str) -> None:
    """ValueError naming the key for a float field of a config section that is NaN or infinite."""
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{prefix}{f.name} must be a finite number, got {value}")


def parse_assignments(items: list[str] | None, flag: str = "--set") -> dict[str, str]:
    """``["a.b=1", "c=x"]`` → ``{"a.b": "1", "c": "x"}``; ValueError naming ``flag`` for an item without ``=``."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{flag} expects KEY=VALUE, got {item!r}")
        out[key.strip()] = value.strip()
    return out


def valid_keys() -> list[str]:
    """Every dotted key ``--set`` accepts (``learner.policy_kwargs.<key>`` and
    ``learner.algo_kwargs.<key>`` take any key)."""
    keys = [f.name for f in dataclasses.fields(TrainConfig) if f.name not in ("env", "learner", "warm_start", "a2c")]
    keys += [f"env.{f.name}" for f in dataclasses.fields(EnvSettings) if f.name != "overrides"]
    keys += [f"env.overrides.{name}" for name in PRESET_FIELDS]
    keys += [f"env.randomize.{name}" for name in RANDOMIZE_KEYS]
    keys += [f"learner.{f.name}" for f in dataclasses.fields(LearnerConfig)]
    keys += [f"warm_start.{f.name}" for f in dataclasses.fields(WarmStartConfig)]
    keys += [f"a2c.{f.name}" for f in dataclasses.fields(A2CConfig)]
    return keys


def dotted_parts(key: str, warn: bool = False) -> list[str]:
    """The path of a dotted key in a config dict: an old name (``env.reward_scale``) and the shorthand
    ``env.w3`` both become ``env.overrides.<field>`` (the old name with a DeprecationWarning if ``warn``)."""
    parts = key.split(".")
    if parts[0] == "env" and parts[-1] in RENAMED_PRESET_FIELDS and parts[1:-1] in ([], ["overrides"]):
        new = RENAMED_PRESET_FIELDS[parts[-1]]  # an old name (issue 28): env.reward_scale
        if warn:
            warn_renamed(".".join(parts), f"env.overrides.{new}")
        parts = ["env", "overrides", new]
    if len(parts) == 2 and parts[0] == "env" and parts[1] in _SHORTHAND:
        parts = ["env", "overrides", parts[1]]  # shorthand env.w3 -> env.overrides.w3
    return parts


def set_dotted(data: dict[str, Any], key: str, value: Any, warn: bool = True) -> None:
    """Set ``key`` (dotted, see the module docstring) in a config dict, validating the key. An old name
    (``env.reward_scale``) sets the new one, with a DeprecationWarning unless ``warn`` is false (a
    search space: its keys name a study's Optuna parameters)."""
    parts = dotted_parts(key, warn)
    free = parts[:2] in (["learner", "policy_kwargs"], ["learner", "algo_kwargs"],
                         ["warm_start", "controller_kwargs"]) and len(parts) == 3
    if ".".join(parts) not in valid_keys() and not free:
        raise ValueError(_unknown_key_message(key))
    node = data
    for part in parts[:-1]:
        if node.get(part) is None:  # e.g. env.randomize.delay on a config without randomize
            node[part] = {}
        node = node[part]
        if not isinstance(node, dict):
            raise ValueError(f"cannot set {key}: {part} is not a mapping")
    node[parts[-1]] = value


def _unknown_key_message(key: str) -> str:
    close = difflib.get_close_matches(key, valid_keys(), n=3, cutoff=0.5)
    last = key.split(".")[-1]
    close += [k for k in valid_keys() if k.split(".")[-1] == last and k not in close]
    hint = f"; did you mean {', '.join(close[:4])}?" if close else "; `sb3_cacc train --show-config` lists the keys"
    return f"unknown config key {key!r}{hint}"


def _check_keys(data: dict[str, Any], prefix: str) -> None:
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if dotted in ("env.overrides", "learner.policy_kwargs", "learner.algo_kwargs", "warm_start.controller_kwargs") \
                and isinstance(value, dict):
            if dotted == "env.overrides":
                for sub in renamed_keys(value, RENAMED_PRESET_FIELDS, "env.overrides."):
                    if sub not in PRESET_FIELDS:
                        raise ValueError(_unknown_key_message(f"env.overrides.{sub}"))
            continue
        if dotted in ("env", "learner", "warm_start", "a2c") and isinstance(value, dict):
            _check_keys(value, dotted + ".")
            continue
        if dotted not in valid_keys():
            if prefix == "env." and key in _SHORTHAND:
                continue
            if prefix == "env." and key in RENAMED_PRESET_FIELDS:  # an old name: a DeprecationWarning
                renamed_keys({key: value}, RENAMED_PRESET_FIELDS, "env.")
                continue
            raise ValueError(_unknown_key_message(dotted))


def _merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) \
                and key not in ("policy_kwargs", "algo_kwargs", "controller_kwargs"):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


# -- typed construction -------------------------------------------------------------------

def _build(cls: type, data: Any, prefix: str) -> Any:
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        raise ValueError(f"{prefix.rstrip('.') or 'config'} must be a mapping, got {data!r}")
    data = dict(data)
    if cls is EnvSettings:  # shorthand: preset fields at env level go to overrides
        overrides = dict(data.get("overrides") or {})
        for key in [k for k in data if k in _SHORTHAND or k in RENAMED_PRESET_FIELDS]:
            overrides[key] = data.pop(key)
        # old names silently: the user's file and --set warned already, a run folder's config.yml need not
        data["overrides"] = renamed_keys(overrides, RENAMED_PRESET_FIELDS, "env.overrides.", warn=False)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise ValueError(_unknown_key_message(prefix + key))
    kwargs = {}
    for key, value in data.items():
        hint = hints[key]
        if hint in (EnvSettings, LearnerConfig, WarmStartConfig, A2CConfig):
            kwargs[key] = _build(hint, value, f"{prefix}{key}.")
        else:
            kwargs[key] = _coerce(value, hint, prefix + key)
    if cls is EnvSettings:
        for key, value in kwargs["overrides"].items():
            if key not in PRESET_FIELDS:
                raise ValueError(_unknown_key_message(f"env.overrides.{key}"))
            kwargs["overrides"][key] = _coerce(value, typing.get_type_hints(Preset)[key], f"env.overrides.{key}")
    return cls(**kwargs)


def _coerce(value: Any, hint: Any, key: str) -> Any:
    """Check/convert ``value`` to the annotated type; ValueError naming ``key`` otherwise."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, arg, key)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError(f"{key}={value!r} has the wrong type; expected {_type_name(hint)}")
    if hint is Any:
        return value
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
    elif hint is str:
        if isinstance(value, str):
            return value
    elif origin is list:
        if isinstance(value, str) and "," in value:
            value = [parse_value(v) for v in value.split(",")]
        if isinstance(value, (list, tuple)):
            return [_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value)]
    elif origin is tuple:
        if isinstance(value, str) and "," in value:
            value = [parse_value(v) for v in value.split(",")]
        if isinstance(value, (list, tuple)) and len(value) == len(args):
            return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    elif origin is dict:
        if isinstance(value, dict):
            return dict(value)
    else:  # pragma: no cover - every annotation above is handled
        return value
    raise ValueError(f"{key}={value!r} has the wrong type; expected {_type_name(hint)}")


def _type_name(hint: Any) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args)
    if origin is list:
        return f"a list of {_type_name(args[0])}"
    if origin is tuple:
        return f"a pair of {_type_name(args[0])}" if len(args) == 2 else "a tuple"
    if origin is dict:
        return "a mapping"
    return {type(None): "null", bool: "true/false", int: "an integer", float: "a number",
            str: "a string"}.get(hint, str(hint))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def config_to_yaml(cfg: TrainConfig) -> str:
    """``config.yml`` text of a run folder (the resolved config, loadable by :meth:`TrainConfig.from_dict`)."""
    return yaml.safe_dump(cfg.to_dict(), sort_keys=False, default_flow_style=None)


__all__ = [
    "ALGOS", "EnvSettings", "LearnerConfig", "WarmStartConfig", "TrainConfig", "load_train_config",
    "default_config_path", "parse_assignments", "parse_value", "apply_env_overrides", "evaluation_settings",
    "valid_keys", "config_to_yaml", "read_yaml", "SCENARIOS", "PRESETS",
]
