"""Every Stable-Baselines3 (and sb3-contrib) algorithm with a continuous action space, as a
parameter-shared independent learner on :class:`~sb3_cacc.wrappers.SharedPolicyVecEnv`.

Which algorithms they are is the registry's (:mod:`sb3_cacc.registry`, family ``sb3``); this module
is what the config, training and loading layers need to know of them besides:

* :func:`sb3_class` imports the class (a one-line error when sb3-contrib is missing);
* :func:`constructor_kwargs` turns a :class:`~sb3_cacc.run_config.LearnerConfig` into the
  class's keywords (the TD3-family fields where the constructor takes them, then
  ``learner.algo_kwargs`` checked against the constructor's signature);
* :func:`policy_description` / :func:`safe_load_sb3` write and read the policy part of
  ``sb3_cacc.json``: the policy class by its alias (``MlpPolicy``), its constructor keywords as
  plain JSON (classes by allow-listed name), and the weights through
  ``torch.load(weights_only=True)`` — nothing is unpickled (the zip and JSON machinery is
  :mod:`sb3_cacc.model_zip`'s, as for every learner).

Nothing here knows about platoons: step conversion lives in the wrapper.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import numpy as np

from .model_zip import (WEIGHTS_NAME, classes_by_name, decode_kwargs, decode_space, encode_kwargs, load_weights,
                        read_entries)
from .registry import LEARNERS, class_names, learner, names

SB3_ALGOS: dict[str, tuple[str, str]] = {name: (LEARNERS[name].module, LEARNERS[name].class_name)
                                          for name in names("sb3")}
"""``--algo`` name -> (package, class), read from :data:`sb3_cacc.registry.LEARNERS` (family ``sb3``).
``sb3_contrib`` ones need the ``contrib`` extra."""

ON_POLICY: frozenset[str] = frozenset(names("sb3", on_policy=True))
"""Learners without a replay buffer (rollouts of ``algo_kwargs.n_steps`` steps per agent slot)."""

CLASS_NAMES: dict[str, str] = {cls: algo for algo, (_, cls) in SB3_ALGOS.items()}
"""Class name as stored in a model's metadata (``PPO``) -> ``--algo`` name (``ppo``)."""

RESERVED = frozenset({"policy", "env", "policy_kwargs", "seed", "device", "verbose", "tensorboard_log",
                      "_init_setup_model"})
"""Constructor keywords ``learner.algo_kwargs`` may not set (the config or the run sets them)."""

OFF_POLICY_FIELDS = ("buffer_size", "learning_starts", "batch_size", "tau", "gamma", "train_freq", "gradient_steps",
                     "policy_delay", "target_policy_noise", "target_noise_clip", "n_steps")
"""LearnerConfig fields passed to an off-policy class where its constructor takes them."""
ON_POLICY_FIELDS = ("batch_size", "gamma")
"""LearnerConfig fields passed to an on-policy class where its constructor takes them (PPO's
``batch_size`` is its minibatch size; ``n_steps`` there is the rollout length: ``algo_kwargs``)."""


def is_sb3(algo: str) -> bool:
    """Whether ``algo`` (an ``--algo`` name) is one of this module's learners (registry family ``sb3``)."""
    return algo in SB3_ALGOS


def sb3_class(algo: str) -> type:
    """The class of ``algo`` (an ``--algo`` name); ValueError with one line when it cannot be imported."""
    return learner(algo).load_class()


def signature_names(cls: type) -> set[str]:
    return set(inspect.signature(cls).parameters) - {"self"}


def check_algo_kwargs(algo: str, algo_kwargs: dict[str, Any]) -> None:
    """ValueError (one line) naming the keys of ``learner.algo_kwargs`` that ``algo``'s class does not take."""
    cls = sb3_class(algo)
    reserved = sorted(set(algo_kwargs) & RESERVED)
    if reserved:
        raise ValueError(f"learner.algo_kwargs cannot set {', '.join(reserved)} (the run sets them; policy "
                         "and policy_kwargs are learner fields)")
    common = sorted(set(algo_kwargs) & set(learner_fields(algo)))
    if common:
        field = "noise_type / learner.noise_std" if common[0] == "action_noise" else common[0]
        raise ValueError(f"learner.algo_kwargs sets {', '.join(common)}: use learner.{field} instead")
    unknown = sorted(set(algo_kwargs) - signature_names(cls))
    if unknown:
        raise ValueError(f"learner.algo_kwargs: {cls.__name__} takes no argument {', '.join(map(repr, unknown))}; "
                         f"it takes {', '.join(sorted(signature_names(cls) - RESERVED - set(learner_fields(algo))))}")


def learner_fields(algo: str) -> tuple[str, ...]:
    """The LearnerConfig fields that reach ``algo``'s constructor (besides ``learning_rate``)."""
    params = signature_names(sb3_class(algo))
    fields = ON_POLICY_FIELDS if learner(algo).on_policy else OFF_POLICY_FIELDS
    return tuple(f for f in fields if f in params) + (("action_noise",) if "action_noise" in params else ())


def constructor_kwargs(algo: str, learner: Any, factor: int, learning_rate: Any, action_noise: Any,
                       n_steps: int) -> dict[str, Any]:
    """Keywords of ``algo``'s constructor from a LearnerConfig: the fields of :func:`learner_fields`
    (``buffer_size``/``learning_starts`` times ``factor``, platoon steps -> agent transitions), then
    ``learner.algo_kwargs``; ``policy_kwargs`` resolved (:func:`resolve_policy_kwargs`)."""
    values = dict(buffer_size=learner.buffer_size * factor, learning_starts=learner.learning_starts * factor,
                  batch_size=learner.batch_size, tau=learner.tau, gamma=learner.gamma,
                  train_freq=learner.train_freq, gradient_steps=learner.gradient_steps,
                  policy_delay=learner.policy_delay, target_policy_noise=learner.target_policy_noise,
                  target_noise_clip=learner.target_noise_clip, n_steps=n_steps, action_noise=action_noise)
    kwargs = {name: values[name] for name in learner_fields(algo)}
    kwargs.update(learner.algo_kwargs)
    policy_kwargs = dict(learner.policy_kwargs)
    if learner.net_arch is not None:
        policy_kwargs.setdefault("net_arch", learner.net_arch)
    return dict(kwargs, learning_rate=learning_rate, policy_kwargs=resolve_policy_kwargs(policy_kwargs))


# -- policy_kwargs: classes by name -----------------------------------------------------------

CLASS_KEYS = ("features_extractor_class", "activation_fn", "optimizer_class")
"""``policy_kwargs`` entries that name a class; YAML gives the name (``AttentionExtractor``, ``Tanh``, ``Adam``)."""


def resolve_policy_kwargs(policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` with class names (:data:`CLASS_KEYS`) resolved against the allow-list of
    :data:`sb3_cacc.model_zip.ALLOWED_CLASSES`; ValueError naming an unknown one."""
    out = dict(policy_kwargs)
    known = None
    for key in CLASS_KEYS:
        value = out.get(key)
        if isinstance(value, str):
            known = known or classes_by_name()
            if value not in known:
                allowed = sorted(k for k in known if "." not in k)
                raise ValueError(f"learner.policy_kwargs.{key}={value!r} is not known; allowed: {', '.join(allowed)}")
            out[key] = known[value]
    return out


# -- safe model files -------------------------------------------------------------------------

def policy_description(model: Any) -> tuple[str, dict[str, Any]]:
    """``(policy alias, JSON of its constructor keywords)`` of an SB3 model, for ``sb3_cacc.json``.

    The keywords are the policy's own ``_get_constructor_parameters()`` (what SB3's load rebuilds it
    from) updated with ``model.policy_kwargs`` (some policies, e.g. RecurrentPPO's, leave theirs
    out), without the spaces and the schedule; classes are stored by allow-listed name.
    """
    alias = next((name for name, cls in type(model).policy_aliases.items() if cls is type(model.policy)),
                 type(model.policy).__name__)
    params = {k: v for k, v in model.policy._get_constructor_parameters().items()
              if k not in ("observation_space", "action_space", "lr_schedule")}
    params.update(model.policy_kwargs)
    return alias, encode_kwargs(params)


class SafeSB3Model:
    """An SB3 policy rebuilt by :func:`safe_load_sb3`: SB3's ``predict``; cannot train.

    A recurrent policy keeps its LSTM state between calls of ``predict`` (the evaluation loop passes
    none) and starts over at :meth:`bind` (a new batch of episodes).
    """

    def __init__(self, policy: Any, metadata: dict[str, Any]) -> None:
        self.policy, self.metadata, self.algo = policy, metadata, metadata["algo"]
        self.observation_space, self.action_space = policy.observation_space, policy.action_space
        self.recurrent = hasattr(policy, "lstm_actor")
        self._state: Any = None
        self._start: np.ndarray | None = None

    def bind(self, env: Any) -> None:
        self._state, self._start = None, None

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        if not self.recurrent:
            return self.policy.predict(observation, state, episode_start, deterministic)
        if state is None:
            n = len(observation)
            if self._start is None or len(self._start) != n:
                self._state, self._start = None, np.ones(n, dtype=bool)
            actions, self._state = self.policy.predict(observation, self._state, self._start, deterministic)
            self._start = np.zeros(n, dtype=bool)
            return actions, self._state
        return self.policy.predict(observation, state, episode_start, deterministic)

    def __repr__(self) -> str:
        return f"SafeSB3Model({self.algo}, {self.metadata.get('policy')})"


def safe_load_sb3(path: Path, meta: dict[str, Any]) -> SafeSB3Model:
    """Rebuild the SB3 policy of a zip from its ``sb3_cacc.json`` (class alias + keywords) and load
    ``policy.pth`` with ``torch.load(weights_only=True)``; ValueError (one line) otherwise."""
    cls: Any = sb3_class(CLASS_NAMES[meta["algo"]])  # an SB3 algorithm class (policy_aliases)
    policy_class = cls.policy_aliases.get(meta.get("policy"))
    if policy_class is None:
        raise ValueError(f"{path}: a {meta['algo']} policy {meta.get('policy')!r} cannot be rebuilt safely "
                         f"(known: {', '.join(cls.policy_aliases)}); use --trust-pickle")
    try:
        kwargs = decode_kwargs(meta.get("policy_kwargs") or {}, "policy_kwargs")
    except ValueError as exc:
        raise ValueError(f"{path} cannot be rebuilt safely: {exc}") from None
    policy = policy_class(decode_space(meta["observation_space"]), decode_space(meta["action_space"]),
                          lambda _: 0.0, **kwargs)
    _, files, label = read_entries(path, (WEIGHTS_NAME,), algos=class_names("sb3"))
    load_weights(policy, files[WEIGHTS_NAME], label)
    return SafeSB3Model(policy, meta)


__all__ = ["SB3_ALGOS", "ON_POLICY", "CLASS_NAMES", "sb3_class", "check_algo_kwargs", "constructor_kwargs",
           "resolve_policy_kwargs", "policy_description", "safe_load_sb3", "SafeSB3Model", "is_sb3"]
