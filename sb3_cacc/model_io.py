"""Model files: the one module that builds learners from a config, saves them with their
``sb3_cacc.json`` description and loads them back (safely or trusted).

* **Names.** The learners are :mod:`sb3_cacc.registry`'s; :data:`LEARNER_CLASSES` (``--algo`` name
  -> class name) is read from it. A model's metadata stores the class name (``algo``), and
  :func:`algo_class` takes either.
* **Building.** :func:`build_model` turns a :class:`~sb3_cacc.run_config.TrainConfig` into a
  fresh learner on its VecEnv; step counts are converted once, by :func:`sb3_cacc.steps.slot_factor`.
* **Saving.** :func:`save_model` writes the zip atomically; MATD3/MADDPG and the networked A2C
  family write their ``sb3_cacc.json`` themselves, SB3's learners get :func:`model_metadata`.
* **Loading.** :func:`read_metadata` reads the JSON of any model zip (:mod:`sb3_cacc.model_zip`,
  allowing every learner's class); :func:`load_saved` rebuilds a model for acting: safely (never
  unpickling) through the learner family's own safe loader
  (:func:`sb3_cacc.matd3.serialization.safe_load`, :func:`sb3_cacc.sb3_algos.safe_load_sb3`,
  :func:`sb3_cacc.nc.algo.load_nc_model`), or with SB3's full ``load`` when ``trust_pickle``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from . import __version__
from .callbacks import check_parameters
from .common.noise import exploration_noise
from . import model_zip
from .model_zip import FORMAT, METADATA_NAME, add_metadata, encode_space
from .registry import LEARNERS, class_names, learner, learner_of
from .run_config import TrainConfig
from .steps import platoon_steps, resolve_n_steps, slot_factor
from .utils import atomic_write_with

LEARNER_CLASSES: dict[str, str] = {name: spec.class_name for name, spec in LEARNERS.items()}
"""``--algo`` name -> the class that trains it, as a model's metadata names it (``algo``)."""
MODEL_CLASSES: tuple[str, ...] = class_names()
"""The ``algo`` entry of a model's metadata: the class that saved it."""


# -- names ------------------------------------------------------------------------------------

def algo_name(algo: str) -> str:
    """The ``--algo`` name of ``algo`` (itself, or a class name of a model's metadata)."""
    return learner_of(algo).name


def algo_class(algo: str) -> type:
    """The learner class of ``algo``: an ``--algo`` name or a class name (``MATD3``, ``PPO``, ``ConseNet``, ...)."""
    return learner_of(algo).load_class()


# -- building ---------------------------------------------------------------------------------

def _schedule(rate: float | None, kind: str) -> Any:
    """A learning rate for SB3: the float, or ``rate · progress_remaining`` (``linear``)."""
    if rate is None or kind == "constant":
        return rate
    from stable_baselines3.common.utils import LinearSchedule

    return LinearSchedule(rate, 0.0, 1.0)


def _action_noise(cfg: TrainConfig, env: Any) -> Any:
    return exploration_noise(cfg.learner.noise_type, cfg.learner.noise_std, env.action_space.shape[0])


def build_model(cfg: TrainConfig, env: Any, verbose: int = 0) -> Any:
    """A fresh learner for ``cfg`` on ``env`` (:func:`sb3_cacc.training.make_train_env`); replay
    capacity and ``learning_starts`` are converted from platoon steps to the learner's unit."""
    spec = learner(cfg.algo)
    cls = spec.load_class()
    if spec.family == "nc":  # the networked A2C family has its own config section
        from .nc.algo import build_from_config

        return build_from_config(cfg, env, verbose)
    lr = cfg.learner
    factor = slot_factor(cls, env)
    if spec.family == "sb3":
        from .sb3_algos import constructor_kwargs

        kwargs = constructor_kwargs(cfg.algo, lr, factor, _schedule(lr.learning_rate, lr.lr_schedule),
                                    _action_noise(cfg, env), resolve_n_steps(lr.n_steps, env))
        return cls(lr.policy, env, seed=cfg.seed, device=lr.device, verbose=verbose, **kwargs)
    policy_kwargs = dict(lr.policy_kwargs)
    if lr.net_arch is not None:
        policy_kwargs.setdefault("net_arch", lr.net_arch)
    return cls(lr.policy, env, learning_rate=_schedule(lr.learning_rate, lr.lr_schedule),
               critic_learning_rate=_schedule(lr.critic_learning_rate, lr.lr_schedule),
               buffer_size=lr.buffer_size * factor, learning_starts=lr.learning_starts * factor,
               batch_size=lr.batch_size, tau=lr.tau, gamma=lr.gamma, train_freq=lr.train_freq,
               gradient_steps=lr.gradient_steps, action_noise=_action_noise(cfg, env),
               # no noise configured (none, or std 0) is no noise, not the class's default Gaussian
               exploration_noise=0.0 if lr.noise_type == "none" else lr.noise_std, policy_delay=lr.policy_delay,
               target_policy_noise=lr.target_policy_noise, target_noise_clip=lr.target_noise_clip,
               policy_kwargs=policy_kwargs, seed=cfg.seed, device=lr.device, verbose=verbose,
               n_steps=resolve_n_steps(lr.n_steps, env), share_parameters=lr.share_parameters,
               critic_action=lr.critic_action, reward_scale=lr.reward_scale, actor_reg=lr.actor_reg,
               normalize_targets=lr.normalize_targets, actor_objective=lr.actor_objective,
               actor_learning_starts=lr.actor_learning_starts, compile_updates=lr.compile_updates)


# -- saving -----------------------------------------------------------------------------------

def model_metadata(model: Any, cfg: TrainConfig, env: Any) -> dict[str, Any]:
    """``sb3_cacc.json`` of an SB3 model, in the learner's format
    (:func:`sb3_cacc.matd3.serialization.model_metadata`; the policy as its alias and constructor
    keywords, :func:`sb3_cacc.sb3_algos.policy_description`) plus the run's ``train_config``."""
    from .sb3_algos import policy_description

    policy, policy_kwargs = policy_description(model)
    return {
        "format": FORMAT, "algo": type(model).__name__, "policy": policy,
        "policy_kwargs": policy_kwargs, "share_parameters": True, "n_agents": env.n_agents,
        "observation_space": encode_space(model.observation_space), "action_space": encode_space(model.action_space),
        "env_config": json.loads(json.dumps(env.config.to_dict(), default=str)),
        "num_timesteps": platoon_steps(model), "timesteps_unit": "platoon steps",
        "sb3_num_timesteps": int(model.num_timesteps), "sb3_cacc_version": __version__,
        "train_config": cfg.to_dict(),
    }


def save_model(model: Any, path: str | Path, cfg: TrainConfig, env: Any) -> None:
    """``model.save`` plus the sb3_cacc JSON (``sb3_cacc.json`` in the zip), atomically; refuses
    (:class:`~sb3_cacc.common.guards.TrainingDivergedError`) a model with NaN/inf parameters."""
    check_parameters(model)
    meta = model_metadata(model, cfg, env) if learner(cfg.algo).family == "sb3" else None

    def write(tmp: Path) -> None:
        model.save(tmp)  # MATD3/MADDPG and the A2C family write their sb3_cacc.json themselves
        if meta is not None:
            add_metadata(tmp, meta, allow_nan=True)

    atomic_write_with(path, write, suffix=".zip")


# -- loading ----------------------------------------------------------------------------------

def read_metadata(path: str | Path) -> dict[str, Any]:
    """The sb3_cacc JSON of a model zip of any learner, with the env it was trained on
    (:func:`sb3_cacc.model_zip.read_metadata`); a one-line ``ValueError`` / ``FileNotFoundError`` otherwise."""
    meta = model_zip.read_metadata(path, MODEL_CLASSES)
    if not meta.get("env_config"):
        raise ValueError(f"{path} is not a valid sb3_cacc model (its {METADATA_NAME} names no env)")
    return meta


def load_saved(path: str | Path, meta: dict[str, Any] | None = None, trust_pickle: bool = False) -> Any:
    """The model of a zip, rebuilt for acting (``predict``): by the safe loader of its learner
    family (never unpickling), or by SB3's full ``load`` with ``trust_pickle`` (files you trust)."""
    path = Path(path)
    meta = read_metadata(path) if meta is None else meta
    spec = learner_of(meta["algo"])
    try:
        if trust_pickle:
            cls: Any = spec.load_class()  # every learner class has SB3's classmethod load
            return cls.load(path, device="cpu")
        if spec.family == "sb3":
            from .sb3_algos import safe_load_sb3

            return safe_load_sb3(path, meta)
        if spec.family == "nc":
            from .nc.algo import load_model as load_nc

            return load_nc(path)
        from .matd3.serialization import safe_load

        return safe_load(str(path))
    except (ValueError, FileNotFoundError):
        raise
    except Exception as exc:  # a damaged member inside a readable zip
        message = str(exc).splitlines()[0] if str(exc) else ""
        raise ValueError(f"cannot load {path}: {type(exc).__name__}: {message}") from None


def init_from_model(model: Any, path: str | Path, meta: dict[str, Any] | None = None) -> None:
    """Start ``model`` from the weights and optimizer state saved in ``path`` (``init_model``,
    fine-tuning): SB3's ``set_parameters`` with an exact match, which reads the zip's tensors only
    (no pickled objects). The zip must hold a model of the same class, policy and spaces; the
    replay buffer and the counters of ``model`` stay as they are (empty, 0).

    :raises ValueError: one line, when the file is not such a model.
    """
    path = Path(path)
    meta = read_metadata(path) if meta is None else meta  # FileNotFoundError / ValueError, one line
    if meta["algo"] != type(model).__name__:
        raise ValueError(f"init_model={path} is a {meta['algo']} model; this run trains {type(model).__name__}")
    try:
        model.set_parameters(str(path), exact_match=True, device=model.device)
    except (RuntimeError, ValueError, KeyError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"init_model={path} does not fit this run's model ({first[:200]}); it needs the same "
                         "policy and the same observation and action spaces (env.n_vehicles, max_delay, ...)") from None


__all__ = ["LEARNER_CLASSES", "MODEL_CLASSES", "algo_name", "algo_class", "resolve_n_steps", "build_model",
           "model_metadata", "save_model", "read_metadata", "load_saved", "init_from_model", "METADATA_NAME"]
