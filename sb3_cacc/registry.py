"""The one table of learners: every ``--algo`` name, the class that trains it and what the
config, training, tuning and model-file layers need to know of it (after BenchMARL's
``algorithm_config_registry``, whose config classes answer ``on_policy()``,
``has_centralized_critic()``).

Code asks the table a question (``learner(cfg.algo).on_policy``, ``names(warm_start=True)``)
instead of testing names (``algo in ("damarl", "maddpg")``; ``tests/test_layout.py`` checks that no
other module does). A new learner is one row of :data:`LEARNERS` (its ``summary`` is what
``train --algo`` / ``tune --algo`` say of it in ``--help``, :func:`describe`), a config
``sb3_cacc/configs/{name}.yaml``, and its family's builder and safe loader
(:mod:`sb3_cacc.model_io`).

Nothing is imported here: a row names its class by dotted path (``module:Class``) and
:meth:`Learner.load_class` imports it when asked, so the config layer and ``--help`` stay light.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

FAMILIES: tuple[str, ...] = ("matd3", "sb3", "nc")
"""``matd3``: :mod:`sb3_cacc.matd3` (MATD3/MADDPG, centralised critics, the ``learner`` section);
``sb3``: an SB3 / sb3-contrib algorithm with one policy for every agent slot
(:class:`~sb3_cacc.wrappers.SharedPolicyVecEnv`, :mod:`sb3_cacc.sb3_algos`; extra keywords in
``learner.algo_kwargs``); ``nc``: Chu et al.'s networked A2C family (:mod:`sb3_cacc.nc`, the
``a2c`` section)."""


@dataclass(frozen=True)
class Learner:
    """One ``--algo`` name and what it can do."""

    name: str
    """The ``--algo`` name (``damarl``)."""
    class_path: str
    """``module:Class`` of the class that trains it; ``Class`` is what a model's ``sb3_cacc.json`` stores."""
    family: str
    """One of :data:`FAMILIES`: who builds, saves and safely loads it."""
    label: str
    """Its name in results tables and figures (``DAMARL``, ``IPPO``)."""
    on_policy: bool = False
    """No replay buffer: training moves in whole rollouts (SB3's ``n_steps``, ``a2c.n_steps``)."""
    masks_absent_agents: bool = False
    """Trains on platoons smaller than their slots (``env.randomize.n_vehicles``)."""
    warm_start: bool = False
    """Takes the optional warm start from a classical controller (``warm_start`` section)."""
    tunable: bool = False
    """Offered by ``sb3_cacc tune --algo`` (the search spaces name its ``learner`` fields)."""
    consensus: bool = False
    """Averages per-agent critics with the neighbours' (needs per-agent networks)."""
    extra: str | None = None
    """The pip extra its class needs (``contrib``: sb3-contrib), ``None`` = the base install."""
    config: str = ""
    """Stem of its shipped default config, ``sb3_cacc/configs/{config}.yaml`` (default: ``name``)."""
    summary: str = ""
    """What it trains, one line for ``--help`` (:func:`describe`; required): ``train --algo`` and
    ``tune --algo`` list every name with it, so a new row appears there without editing the CLI."""

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"{self.name}: family {self.family!r} is not one of {', '.join(FAMILIES)}")
        if not self.summary.strip() or "\n" in self.summary:
            raise ValueError(f"{self.name}: a learner needs a one-line summary for --help")
        if not self.config:
            object.__setattr__(self, "config", self.name)

    @property
    def module(self) -> str:
        """The module of its class (``stable_baselines3``)."""
        return self.class_path.partition(":")[0]

    @property
    def class_name(self) -> str:
        """Its class's name, as a model's metadata stores it (``algo``: ``MATD3``, ``PPO``)."""
        return self.class_path.partition(":")[2]

    def load_class(self) -> Any:
        """Import and return its class; a one-line ``ValueError`` when the extra it needs is missing."""
        try:
            module = importlib.import_module(self.module)
        except ImportError:
            if self.extra is None:
                raise
            raise ValueError(f"algo {self.name} needs {self.module.replace('_', '-')}: pip install "
                             f"'sb3_cacc[{self.extra}]' (or pip install {self.module.replace('_', '-')})") from None
        return getattr(module, self.class_name)


_MULTI_AGENT: dict[str, Any] = dict(masks_absent_agents=True, warm_start=True, tunable=True)
"""MATD3/MADDPG's flags: per-slot masks, the warm start's extension points, the tuning search spaces."""

_SHARED = "that SB3 algorithm, one policy for every agent slot (keywords: learner.algo_kwargs)"
_CONTRIB = "that sb3-contrib algorithm, one policy for every agent slot (keywords: learner.algo_kwargs)"
_NC = "Chu et al.'s networked A2C (settings: the a2c section)"

LEARNERS: dict[str, Learner] = {spec.name: spec for spec in (
    Learner("damarl", "sb3_cacc.matd3:MATD3", "matd3", "DAMARL", **_MULTI_AGENT,
            summary="MATD3 + attention policy + delay-aware observations + OVM filter"),
    Learner("maddpg", "sb3_cacc.matd3:MADDPG", "matd3", "MADDPG", **_MULTI_AGENT,
            summary="MADDPG (centralised DDPG critic, MLP actor) on the delayed env, no action buffer, no filter"),
    Learner("td3", "stable_baselines3:TD3", "sb3", "ITD3", tunable=True, summary=_SHARED),
    Learner("ppo", "stable_baselines3:PPO", "sb3", "IPPO", on_policy=True, summary=_SHARED),
    Learner("a2c", "stable_baselines3:A2C", "sb3", "IA2C (SB3)", on_policy=True, summary=_SHARED),
    Learner("sac", "stable_baselines3:SAC", "sb3", "ISAC", summary=_SHARED),
    Learner("ddpg", "stable_baselines3:DDPG", "sb3", "IDDPG", summary=_SHARED),
    Learner("tqc", "sb3_contrib:TQC", "sb3", "ITQC", extra="contrib", summary=_CONTRIB),
    Learner("recurrent_ppo", "sb3_contrib:RecurrentPPO", "sb3", "IPPO-LSTM", on_policy=True, extra="contrib",
            summary=_CONTRIB),
    Learner("ia2c", "sb3_cacc.nc.algo:IA2C", "nc", "IA2C", on_policy=True, summary=_NC),
    Learner("consenet", "sb3_cacc.nc.algo:ConseNet", "nc", "ConseNet", on_policy=True, consensus=True, summary=_NC),
    Learner("neurcomm", "sb3_cacc.nc.algo:NeurComm", "nc", "NeurComm", on_policy=True, summary=_NC),
)}
"""``--algo`` name -> :class:`Learner`, in the order ``--help`` lists them."""

ALGOS: tuple[str, ...] = tuple(LEARNERS)
"""Every ``--algo`` name (also :data:`sb3_cacc.run_config.ALGOS`).
``damarl`` = MATD3 + attention policy + delay-aware observations + OVM filter;
``maddpg`` = MADDPG (centralized DDPG critic, MLP actor) on the delayed env without the action
buffer or the filter; ``td3``, ``ppo``, ``a2c``, ``sac``, ``ddpg``, ``tqc``, ``recurrent_ppo`` =
that SB3 / sb3-contrib algorithm with one policy for every agent slot
(:class:`~sb3_cacc.wrappers.SharedPolicyVecEnv`, :mod:`sb3_cacc.sb3_algos`); ``ia2c``,
``consenet``, ``neurcomm`` = Chu et al.'s networked A2C family (:mod:`sb3_cacc.nc`, settings in
the ``a2c`` section, which is not SB3's ``a2c`` algorithm)."""
DEFAULT_ALGO = "damarl"
"""What ``train`` and ``tune`` train without ``--algo``."""
_BY_CLASS = {spec.class_name: spec for spec in LEARNERS.values()}


def learner(algo: str) -> Learner:
    """The row of ``algo`` (an ``--algo`` name); a one-line ``ValueError`` naming the allowed values otherwise."""
    spec = LEARNERS.get(algo)
    if spec is None:
        raise ValueError(f"algo={algo!r} is not known; allowed values: {', '.join(ALGOS)}")
    return spec


def learner_of(algo: str) -> Learner:
    """The row of ``algo``: an ``--algo`` name or the class name a model's metadata stores (``MATD3``,
    ``PPO``; the first row of that class); a one-line ``ValueError`` otherwise."""
    return _BY_CLASS[algo] if algo in _BY_CLASS and algo not in LEARNERS else learner(algo)


def names(family: str | None = None, **flags: bool) -> tuple[str, ...]:
    """The ``--algo`` names of ``family`` (any if ``None``) whose flags have the given values,
    e.g. ``names(warm_start=True)`` -> ``("damarl", "maddpg")``."""
    unknown = sorted(set(flags) - set(Learner.__dataclass_fields__))
    if unknown:
        raise TypeError(f"Learner has no flag {', '.join(unknown)}")
    return tuple(name for name, spec in LEARNERS.items()
                 if (family is None or spec.family == family)
                 and all(getattr(spec, flag) == value for flag, value in flags.items()))


def class_names(family: str | None = None) -> tuple[str, ...]:
    """The class names (a model's ``algo`` entry) of ``family``'s learners (all if ``None``), without repeats."""
    return tuple(dict.fromkeys(LEARNERS[name].class_name for name in names(family)))


def describe(algos: tuple[str, ...] | None = None) -> str:
    """``--algo``'s help, from the rows' summaries: ``damarl = MATD3 + ...; td3, ppo, ... = that SB3
    algorithm ...`` for ``algos`` (every name if ``None``), in the table's order; consecutive rows with
    the same summary and extra share one entry, a row with an extra says what to install. Ready for
    argparse's ``help=`` (which %-formats it: a ``%`` comes out doubled)."""
    groups: list[tuple[list[str], str]] = []
    for name in ALGOS if algos is None else algos:
        spec = learner(name)
        text = spec.summary + (f" (needs {spec.module.replace('_', '-')}: pip install 'sb3_cacc[{spec.extra}]')"
                               if spec.extra else "")
        if groups and groups[-1][1] == text:
            groups[-1][0].append(name)
        else:
            groups.append(([name], text))
    return "; ".join(f"{', '.join(group)} = {text}" for group, text in groups).replace("%", "%%")


def or_list(algos: tuple[str, ...]) -> str:
    """``damarl or maddpg``, ``a, b or c``: names for a message."""
    return " or ".join(algos) if len(algos) < 3 else f"{', '.join(algos[:-1])} or {algos[-1]}"


__all__ = ["FAMILIES", "Learner", "LEARNERS", "ALGOS", "DEFAULT_ALGO", "learner", "learner_of", "names", "class_names",
           "describe", "or_list"]
