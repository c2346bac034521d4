"""A tuning worker: open (or join) a study, run trials until the study's global budget is spent.

Any number of workers, on one machine or many, may run :func:`tune` against the same study.
``n_trials`` is the budget of the *study*, not of a worker: it counts finished trials
(``COMPLETE`` and ``PRUNED``); a ``FAIL`` (a crash, a killed worker) does not use it up. Before
every trial a worker, under the storage's ask lock, fails the stale trials of dead workers
(retrying each once), then counts: if ``finished >= n_trials`` it stops; if
``finished + running >= n_trials`` the rest of the budget is held by other workers' running
trials, so it waits (one of them may still die and hand its share back); otherwise it asks for a
trial, which is then visible to the next worker before the lock is released. So the study ends
with exactly ``n_trials`` finished trials, however many workers share it.

Each trial's sampler is seeded with ``seed + trial number``: one worker replays a study exactly,
and workers never draw the same random start-up trials.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
import yaml
from optuna.exceptions import ExperimentalWarning
from optuna.trial import TrialState

from ..registry import DEFAULT_ALGO
from .objective import BASELINE_ATTR, Objective, ObjectiveSettings
from .space import SearchSpace, SearchSpaceError, load_search_space
from .storage import WORKER_ATTR, StorageError, StorageHandle, open_storage, redacted_logging, worker_identity

logger = logging.getLogger("sb3_cacc.tuning")

FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)
REPO_TUNING = Path(__file__).resolve().parents[2] / "tuning"
DEFAULT_SEARCH_SPACE = REPO_TUNING / "search_space.yaml"
DEFINITION_ATTR = "definition"
"""Study user attribute: what every worker of the study must agree on (checked when joining)."""


class TuneError(RuntimeError):
    """Bad input or an unusable storage; the message is one line and holds no password."""


@dataclass
class TuneSettings:
    """One ``sb3_cacc tune`` invocation. ``None`` = the search-space file's ``study:`` value or the default."""

    algo: str = DEFAULT_ALGO
    """Learner to tune: ``damarl``, ``maddpg`` or ``td3`` (the registry's ``tunable`` learners)."""
    scenario: str = "catchup"
    n_vehicles: int = 8
    delay: float | None = None
    """Action delay τ (s); ``None`` = the preset's (0.5 s)."""
    timesteps: int = 100_000
    """Training length of each trial, in platoon steps."""
    n_trials: int = 50
    """Global budget: finished (complete or pruned) trials of the study, over all workers."""
    study_name: str | None = None
    """Default ``{algo}-{scenario}-n{n_vehicles}``."""
    storage: str | None = None
    """Journal file path or SQLAlchemy URL; default ``<out>/study.journal``."""
    search_space: str | None = None
    """Search-space YAML; default ``tuning/search_space.yaml``."""
    seed: int = 0
    """Seed of the samplers (trial k: seed + k) and of every trial's training."""
    out: str | None = None
    """Where the best config and the report go; default ``runs/tune/<study_name>``."""
    multi_objective: bool = False
    config_file: str | None = None
    """Base train config every trial starts from (``train --config``)."""
    overrides: dict[str, str] = field(default_factory=dict)
    """Dotted-key overrides of the base train config (``--set``)."""
    eval_episodes: int = 20
    eval_seed: int = 10_000
    n_evaluations: int = 2
    intermediate_episodes: int = 10
    """Episodes of each intermediate (pruning) evaluation."""
    prune_warmup: float = 0.5
    """Fraction of each trial's training before the pruner may stop it (``0``: from the first evaluation)."""
    max_collisions: int = 0
    trial_seeds: int = 1
    """Training seeds per trial (seed, seed + 1, ...): a trial scores their mean R̄, so that it ranks
    configurations rather than seeds, at trial_seeds times the cost."""
    pruner: str = "median"
    """``median`` or ``none``."""
    n_startup_trials: int = 5
    """Random trials before TPE models the results, and completed trials before pruning starts."""
    heartbeat_interval: int = 60
    """RDB storages: seconds between a running trial's heartbeats."""
    grace_period: int = 180
    """RDB storages: a running trial without a heartbeat for this long is failed (and retried)."""
    max_retry: int = 1
    """How often a trial whose worker died is retried."""
    baseline: bool = False
    """Enqueue the base config's own values of the tuned keys as a trial (once per study), so the
    study scores its starting point on its own episodes, next to what it finds."""
    poll_interval: float = 5.0
    """Seconds between checks while the rest of the budget is held by other workers."""

    @classmethod
    def resolve(cls, explicit: dict[str, Any], study_section: dict[str, Any] | None = None) -> "TuneSettings":
        """Built-in defaults < the search space's ``study:`` section < ``explicit`` (non-None) values."""
        names = {f.name for f in dataclasses.fields(cls)}
        section = dict(study_section or {})
        banned = sorted(set(section) & {"storage", "out", "search_space"})
        if banned:
            raise TuneError(f"the study section cannot set {', '.join(banned)} (pass them as flags)")
        unknown = sorted(set(section) - names)
        if unknown:
            raise TuneError(f"unknown study setting(s) {', '.join(unknown)}; allowed: {', '.join(sorted(names))}")
        values = dict(section, **{k: v for k, v in explicit.items() if v is not None})
        settings = cls(**values)
        settings.check()
        return settings

    def check(self) -> None:
        for name in ("n_trials", "timesteps", "eval_episodes", "intermediate_episodes", "trial_seeds",
                     "heartbeat_interval", "grace_period"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise TuneError(f"{name} must be an integer >= 1, got {getattr(self, name)!r}")
        for name in ("n_evaluations", "max_collisions", "max_retry", "n_startup_trials"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 0:
                raise TuneError(f"{name} must be an integer >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.prune_warmup, (int, float)) or not 0 <= self.prune_warmup < 1:
            raise TuneError(f"prune_warmup must be a fraction of the training in [0, 1), got {self.prune_warmup!r}")
        if self.pruner not in ("median", "none"):
            raise TuneError(f"pruner={self.pruner!r} is not known; allowed: median, none")
        if self.grace_period <= self.heartbeat_interval:
            raise TuneError(f"grace_period ({self.grace_period} s) must exceed heartbeat_interval "
                            f"({self.heartbeat_interval} s)")

    @property
    def name(self) -> str:
        return self.study_name or f"{self.algo}-{self.scenario}-n{self.n_vehicles}"

    @property
    def out_dir(self) -> Path:
        return Path(self.out) if self.out else Path("runs") / "tune" / self.name

    @property
    def storage_url(self) -> str:
        return self.storage or str(self.out_dir / "study.journal")

    def objective_settings(self) -> ObjectiveSettings:
        return ObjectiveSettings(eval_episodes=self.eval_episodes, eval_seed=self.eval_seed,
                                 n_evaluations=self.n_evaluations, intermediate_episodes=self.intermediate_episodes,
                                 prune_warmup=float(self.prune_warmup), max_collisions=self.max_collisions,
                                 multi_objective=self.multi_objective, trial_seeds=self.trial_seeds)


@dataclass
class TuneResult:
    study: optuna.Study
    best_config: Path | None
    """The ready-to-use ``train`` config of the best trial (``None``: no feasible complete trial yet)."""
    n_run: int
    """Trials this worker ran."""


# -- building blocks -------------------------------------------------------------------------------
def base_config(settings: TuneSettings) -> Any:
    """The train config every trial starts from: the algo's defaults, ``--config``, ``--set``, the task flags."""
    from ..run_config import load_train_config

    task = {"env.scenario": settings.scenario, "env.n_vehicles": settings.n_vehicles, "env.delay": settings.delay,
            "timesteps": settings.timesteps, "seed": settings.seed}
    try:
        return load_train_config(settings.algo, settings.config_file, dict(settings.overrides, **task))
    except (ValueError, FileNotFoundError) as e:
        raise TuneError(str(e).splitlines()[0]) from None


def tunable_keys() -> set[str]:
    """The keys a search space may tune: the config's, ``env.<preset field>``, and the old names of preset
    fields (``env.reward_scale``: the shipped spaces keep it, so that their studies' parameter names stay)."""
    from ..envs.config import RENAMED_PRESET_FIELDS
    from ..run_config import PRESET_FIELDS, valid_keys

    return set(valid_keys()) | {f"env.{name}" for name in (*PRESET_FIELDS, *RENAMED_PRESET_FIELDS)}


def config_value(data: dict[str, Any], key: str) -> Any:
    """A tuned key's value in a train config dict: the config's, or for a preset field its preset's."""
    from ..envs.config import PRESETS
    from ..run_config import dotted_parts

    parts = dotted_parts(key)
    if parts[:2] == ["env", "overrides"] and parts[2] not in (data["env"].get("overrides") or {}):
        return getattr(PRESETS[data["env"]["preset"]], parts[2])  # not overridden: the preset's value
    node: Any = data
    for part in parts:
        node = node[part]
    return node


def baseline_params(space: SearchSpace, base: Any) -> dict[str, Any]:
    """The base config's own value of every tuned key, as the study's Optuna parameters.

    :raises TuneError: a value the search space cannot hold (the baseline would not be that config).
    """
    data, params = base.to_dict(), {}
    for p in space.params:
        value = config_value(data, p.key)
        if p.type == "range":
            inside = all(lo <= v <= hi for v, (lo, hi) in zip(value, (p.low, p.high)))
            params.update({f"{p.key}.low": float(value[0]), f"{p.key}.high": float(value[1])})
        elif p.type == "categorical":
            inside = value in p.choices
            params[p.key] = value
        else:
            inside = value is not None and p.low <= value <= p.high
            params[p.key] = value
        if not inside:
            raise TuneError(f"--baseline: the base config's {p.key} = {value!r} is outside the search space "
                            f"({p.to_dict()}); widen the space or leave out --baseline")
    return params


def enqueue_baseline(study: optuna.Study, space: SearchSpace, base: Any) -> bool:
    """Enqueue the base config as a trial unless the study has one; whether it did."""
    if any(BASELINE_ATTR in t.user_attrs for t in study.get_trials(deepcopy=False)):
        return False
    study.enqueue_trial(baseline_params(space, base), user_attrs={BASELINE_ATTR: True})
    return True


def make_sampler(settings: TuneSettings, seed: int) -> optuna.samplers.BaseSampler:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExperimentalWarning)
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=settings.n_startup_trials, multivariate=True,
                                          group=True)


def make_pruner(settings: TuneSettings) -> optuna.pruners.BasePruner:
    if settings.pruner == "none" or settings.multi_objective:
        return optuna.pruners.NopPruner()
    # Optuna's steps are the trials' platoon steps (seed k of trial_seeds from k * timesteps on):
    # no pruning before prune_warmup of a trial's whole training
    total = settings.timesteps * settings.trial_seeds
    return optuna.pruners.MedianPruner(n_startup_trials=settings.n_startup_trials,
                                       n_warmup_steps=int(settings.prune_warmup * total))


def definition(settings: TuneSettings, space: SearchSpace, base: Any) -> dict[str, Any]:
    """What all workers of a study must share (stored on the study, compared when joining)."""
    return {"algo": settings.algo, "scenario": settings.scenario, "n_vehicles": settings.n_vehicles,
            "delay": settings.delay, "timesteps": settings.timesteps, "seed": settings.seed,
            "multi_objective": settings.multi_objective,
            "objective": dataclasses.asdict(settings.objective_settings()),
            "search_space": space.to_dict(), "base_config": base.to_dict()}


def _json(value: Any) -> Any:
    return json.loads(json.dumps(value))


LEGACY_OBJECTIVE = {"prune_warmup": 0.0, "trial_seeds": 1}
"""Objective settings added after studies were stored, with the value those studies ran with."""


def _renamed_definition(theirs: dict[str, Any]) -> dict[str, Any]:
    """A stored study definition read again, so that one written before a config key was renamed
    (issue 28: ``env.overrides.reward_scale``) or an objective setting was added matches this worker's."""
    from ..run_config import TrainConfig

    if isinstance(theirs.get("objective"), dict):
        theirs = dict(theirs, objective=dict(LEGACY_OBJECTIVE, **theirs["objective"]))
    try:
        return dict(theirs, base_config=_json(TrainConfig.from_dict(theirs["base_config"]).to_dict()))
    except (KeyError, TypeError, ValueError):
        return theirs


def _differences(mine: Any, theirs: Any, prefix: str = "") -> list[str]:
    """``key (study: X, this worker: Y)`` for each differing leaf; whole sections for the base config."""
    if isinstance(mine, dict) and isinstance(theirs, dict) and prefix in ("", "objective."):
        return [d for k in [*mine, *(k for k in theirs if k not in mine)]
                for d in _differences(mine.get(k), theirs.get(k), f"{prefix}{k}.")]
    if mine == theirs:
        return []
    name = prefix[:-1]
    if isinstance(mine, dict) or isinstance(theirs, dict):
        return [name]
    return [f"{name} (study: {theirs!r}, this worker: {mine!r})"]


def open_study(settings: TuneSettings, handle: StorageHandle, space: SearchSpace, base: Any) -> optuna.Study:
    """Create the study, or join it after checking its definition matches this worker's."""
    objective = settings.objective_settings()
    mine = _json(definition(settings, space, base))
    study = optuna.create_study(study_name=settings.name, storage=handle.storage, load_if_exists=True,
                                directions=objective.directions, sampler=make_sampler(settings, settings.seed),
                                pruner=make_pruner(settings))
    theirs = study.user_attrs.get(DEFINITION_ATTR)
    if theirs is None:
        study.set_user_attr(DEFINITION_ATTR, mine)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ExperimentalWarning)
            study.set_metric_names(objective.names)
    elif theirs != mine and _renamed_definition(theirs) != mine:
        diff = _differences(mine, _renamed_definition(theirs))
        raise TuneError(f"study {settings.name!r} in {handle.masked} was defined with other settings "
                        f"({'; '.join(diff)} differ); use the same flags and files, or a new --study-name")
    return study


def _counts(study: optuna.Study) -> tuple[int, int]:
    trials = study.get_trials(deepcopy=False, states=FINISHED + (TrialState.RUNNING,))
    finished = sum(t.state in FINISHED for t in trials)
    return finished, len(trials) - finished


class _WorkerObjective:
    """Wraps the objective: releases the ask lock once the trial exists and tags the trial's worker."""

    def __init__(self, objective: Objective, lock: Any) -> None:
        self.objective, self.lock = objective, lock

    def __call__(self, trial: optuna.Trial) -> Any:
        trial.set_user_attr(WORKER_ATTR, worker_identity())
        self.lock.release()
        return self.objective(trial)


def run_worker(study: optuna.Study, objective: Objective, handle: StorageHandle, settings: TuneSettings,
               lock: Any = None) -> int:
    """Run trials of ``study`` until its budget is spent (see the module docstring); trials run here."""
    lock = lock or handle.ask_lock(settings.name)
    wrapped = _WorkerObjective(objective, lock)
    n_run, waiting_since = 0, None
    while True:
        lock.acquire()
        try:
            failed = handle.fail_stale_trials(study)
            if failed:
                logger.warning("trial(s) %s: worker gone, marked FAIL (retried up to %d times)", failed,
                               settings.max_retry)
            finished, running = _counts(study)
            if finished >= settings.n_trials:
                logger.info("study %s: %d/%d trials finished, budget reached", settings.name, finished,
                            settings.n_trials)
                return n_run
            if finished + running >= settings.n_trials:
                if waiting_since is None:
                    waiting_since = time.monotonic()
                    logger.info("study %s: %d finished, %d running elsewhere: waiting for them", settings.name,
                                finished, running)
                lock.release()
                time.sleep(settings.poll_interval)
                continue
            waiting_since = None
            seed = settings.seed + len(study.get_trials(deepcopy=False))  # = the next trial's number
            worker_study = optuna.load_study(study_name=settings.name, storage=handle.storage,
                                             sampler=make_sampler(settings, seed), pruner=make_pruner(settings))
            worker_study.optimize(wrapped, n_trials=1, gc_after_trial=True)
            n_run += 1
        finally:
            lock.release()


# -- results ---------------------------------------------------------------------------------------
def best_trials(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    """The best feasible trial (single objective) or the Pareto front (multi-objective), best first."""
    if len(study.directions) == 1:
        try:
            return [study.best_trial]
        except ValueError:
            return []
    front = study.best_trials
    return sorted(front, key=lambda t: (t.values[0], -t.values[1], t.values[2], t.number))


BEST_CONFIG = "best_config.yaml"
"""The file name of the best trial's train config in a study's output folder."""


def write_best_config(study: optuna.Study, space: SearchSpace, objective: Objective, out_dir: Path) -> Path | None:
    """Write ``best_config.yaml`` (a ``train --config`` file) and ``best_trial.json``; ``None`` if no best yet.

    Multi-objective: the best is the Pareto trial with the fewest collisions, then the best
    tracking; every Pareto trial's config goes to ``pareto/trial_<n>.yaml``.
    """
    from ..run_config import config_to_yaml
    from ..utils import atomic_write_text

    best = best_trials(study)
    if not best:
        return None
    out_dir.mkdir(parents=True, exist_ok=True)

    def config_of(trial: optuna.trial.FrozenTrial) -> Any:
        return objective.trial_config(space.values_from_params(trial.params))

    path = out_dir / BEST_CONFIG
    header = (f"# best trial {best[0].number} of study {study.study_name!r}: values {best[0].values}\n"
              f"# train it with: {train_command(objective.base.algo, path)}\n")
    atomic_write_text(path, header + config_to_yaml(config_of(best[0])))
    if len(study.directions) > 1:
        for trial in best:
            atomic_write_text(out_dir / "pareto" / f"trial_{trial.number}.yaml", config_to_yaml(config_of(trial)))
    summary = {"study": study.study_name, "number": best[0].number, "values": best[0].values,
               "params": best[0].params, "metrics": {k: v for k, v in best[0].user_attrs.items() if k != WORKER_ATTR},
               "pareto_front": [t.number for t in best] if len(study.directions) > 1 else None}
    atomic_write_text(out_dir / "best_trial.json", json.dumps(summary, indent=2) + "\n")
    return path


def train_command(algo: str, config: Path) -> str:
    return f"sb3_cacc train --algo {algo} --config {config}"


def write_run_record(settings: TuneSettings, handle: StorageHandle) -> None:
    """``tune.yml`` in the output folder: the resolved settings, the storage masked."""
    from ..utils import atomic_write_text

    record = dataclasses.asdict(settings)
    record["storage"] = handle.masked
    settings.out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(settings.out_dir / "tune.yml", yaml.safe_dump(record, sort_keys=False))


# -- the front door --------------------------------------------------------------------------------
def load_space(path: str | None) -> SearchSpace:
    path = path or str(DEFAULT_SEARCH_SPACE)
    if path == str(DEFAULT_SEARCH_SPACE) and not DEFAULT_SEARCH_SPACE.is_file():
        raise TuneError("the default search space tuning/search_space.yaml is not here (installed package?): "
                        "pass --search-space FILE")
    try:
        return load_search_space(path)
    except SearchSpaceError as e:
        raise TuneError(str(e)) from None


def tune(settings: TuneSettings | None = None, space: SearchSpace | None = None, train_fn: Any = None,
         **explicit: Any) -> TuneResult:
    """Run one tuning worker (the function behind ``sb3_cacc tune``).

    Pass a :class:`TuneSettings`, or its fields as keywords (``tune(n_trials=3, timesteps=300)``),
    which are resolved over the search space file's ``study:`` section. Returns when the study's
    budget is spent; call it in several processes or machines against one storage to share a study.

    :raises TuneError: bad settings or search space, an unreachable storage, a study defined otherwise.
    """
    if settings is None:
        space = space or load_space(explicit.get("search_space"))
        settings = TuneSettings.resolve(explicit, dict(space.study))
    else:
        settings.check()
        space = space or load_space(settings.search_space)
    base = base_config(settings)
    try:
        space.check_keys(tunable_keys())
    except SearchSpaceError as e:
        raise TuneError(str(e)) from None
    objective = Objective(base, space, settings.objective_settings(), train_fn=train_fn)
    try:
        handle = open_storage(settings.storage_url, settings.heartbeat_interval, settings.grace_period,
                              settings.max_retry)
    except StorageError as e:
        raise TuneError(str(e)) from None
    with redacted_logging(handle.secrets):
        write_run_record(settings, handle)
        lock = handle.ask_lock(settings.name)
        lock.acquire()  # two workers starting together: one creates the study and its definition
        try:
            study = open_study(settings, handle, space, base)
            if settings.baseline and enqueue_baseline(study, space, base):
                logger.info("study %s: the base config's own values enqueued as a trial", settings.name)
        finally:
            lock.release()
        logger.info("study %s on %s: budget %d trials", settings.name, handle.masked, settings.n_trials)
        n_run = run_worker(study, objective, handle, settings, lock)
        best = write_best_config(study, space, objective, settings.out_dir)
    return TuneResult(study, best, n_run)
