"""Training from a :class:`~sb3_cacc.run_config.TrainConfig`, with an optional run folder.

:func:`train` is the one entry point the CLI (``sb3_cacc train``) and the tuner use. With an
``out_dir`` it writes a run folder (the rl-baselines3-zoo's habits)::

    RUN/
      config.yml          resolved TrainConfig (load with TrainConfig.from_dict(yaml.safe_load(...)))
      command.txt         the command line that started (or resumed) the run, one per line
      metadata.json       status (running / interrupted / finished / failed), platoon steps,
                          package, python, torch, SB3, numpy versions, start / end times
      model.zip           the final model (or the model at the interruption), with sb3_cacc metadata
      best_model.zip      the model of the best periodic evaluation
      checkpoints/        model_<steps>_steps.zip (the last ``checkpoint_keep``), replay_buffer_<steps>_steps.pkl
                          (the latest; filled rows only, gzip) and latest.json (the checkpoint --resume
                          continues from); all atomic writes
      tb/                 TensorBoard logs: SB3's and the learner's scalars every log_freq platoon steps, eval/*
      eval_log.csv        periodic evaluations: timesteps (platoon steps), mean_reward, collisions, ...
      train_log.csv       every finished training episode: timesteps, platoon, reward, length, collision
      diagnostics.csv     every log_freq platoon steps: critic/actor loss, Q mean per agent, actor
                          saturation per action dimension, filter override rate, training collision rate
      final_eval.json     the final evaluation (sb3_cacc.evaluation.evaluate's metrics + settings)
      warm_start.json     with a warm start: demonstration steps and return, cloning loss, seconds

``timesteps`` everywhere are platoon steps (:mod:`sb3_cacc.run_config`). SB3's learn loop moves
``n_platoons`` platoon steps at a time, so a run ends at the first multiple of ``n_platoons`` at
or above ``cfg.timesteps``.
"""

from __future__ import annotations

import contextlib
import json
import platform
import shutil
import signal
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .callbacks import (Checkpointer, DiagnosticsLog, EpisodeLog, FiniteGuard, PeriodicEval, ProgressBar,
                        TrainingDivergedError, check_parameters, platoon_steps, truncate_csv)
from .envs import CACCVecEnv, make_vec_env
from .envs.config import scoring_env_kwargs
from .evaluation import evaluate
from .run_config import TrainConfig, config_to_yaml, read_yaml
from .sb3_algos import CLASS_NAMES, is_sb3
from .utils import (atomic_save_replay_buffer, atomic_write_json, atomic_write_text, atomic_write_with,
                    load_replay_buffer, remove_stale_temporaries)

METADATA_MEMBER = "sb3_cacc.json"
"""Name of the JSON metadata entry inside a model zip."""

RUN_ENTRIES = ("config.yml", "command.txt", "metadata.json", "model.zip", "best_model.zip", "checkpoints", "tb",
               "eval_log.csv", "train_log.csv", "diagnostics.csv", "final_eval.json", "curves.png", "warm_start.json")
"""What a run folder may hold (``--force`` removes exactly these)."""


class RunFolderError(ValueError):
    """The output folder cannot take this run (holds another run, or no run to resume)."""


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped by a signal (SIGINT = Ctrl-C, or SIGTERM from a scheduler or ``timeout``),
    after the model and a checkpoint were saved. ``signum`` is the signal's number."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


# -- environment and model ----------------------------------------------------------------

def train_env_kwargs(cfg: TrainConfig) -> dict[str, Any]:
    """The training env's keywords: ``cfg.env``'s, with the collision cost-to-go discounted by the
    learner's γ unless ``env.overrides.cost_to_go_discount`` says otherwise."""
    kwargs = cfg.env.env_kwargs()
    kwargs.setdefault("cost_to_go_discount", cfg.learner.gamma)
    return kwargs


def make_train_env(cfg: TrainConfig, seed: int | None = None) -> Any:
    """The training VecEnv: ``make_vec_env(n_platoons=cfg.n_platoons, seed=..., **train_env_kwargs(cfg))``,
    inside :class:`~sb3_cacc.wrappers.SharedPolicyVecEnv` for the SB3 learners."""
    env = make_vec_env(n_platoons=cfg.n_platoons, seed=cfg.seed if seed is None else seed, **train_env_kwargs(cfg))
    if env.config.varying_size and cfg.algo not in ("damarl", "maddpg"):
        raise ValueError(f"env.randomize.n_vehicles (platoons smaller than their slots) needs a learner that masks "
                         f"absent agents: damarl or maddpg, not {cfg.algo}; fix the size for {cfg.algo}")
    if is_sb3(cfg.algo):
        from .wrappers import SharedPolicyVecEnv

        return SharedPolicyVecEnv(env)
    return env


def resolve_n_steps(n_steps: int | str, env: CACCVecEnv) -> int:
    """``learner.n_steps``: ``auto`` is the env's largest action delay in steps + 1 (randomised
    draws included), so the TD target of an action reaches past its execution; an integer is used
    as it is."""
    return int(env.config.max_action_steps) + 1 if n_steps == "auto" else int(n_steps)


def algo_class(algo: str) -> type:
    """The learner class of ``algo`` (a name of :data:`~sb3_cacc.run_config.ALGOS`, or a class name
    as stored in a model's metadata: ``MATD3``/``MADDPG``/``TD3``/``PPO``/``IA2C``/``ConseNet``/...)."""
    algo = {"MATD3": "damarl", "MADDPG": "maddpg", **CLASS_NAMES}.get(algo, algo)
    nc = _nc_class(algo)
    if nc is not None:
        return nc
    if is_sb3(algo):
        from .sb3_algos import sb3_class

        return sb3_class(algo)
    import sb3_cacc

    if algo not in ("damarl", "maddpg"):
        from .run_config import ALGOS

        raise ValueError(f"algo={algo!r} is not known; allowed values: {', '.join(ALGOS)}")
    return sb3_cacc.MATD3 if algo == "damarl" else sb3_cacc.MADDPG


def _nc_class(algo: str) -> type | None:
    """The :mod:`sb3_cacc.nc` learner of ``algo`` (config name or class name), else None."""
    from .nc.config import NC_ALGOS

    names = {"IA2C": "ia2c", "ConseNet": "consenet", "NeurComm": "neurcomm"}
    if algo not in NC_ALGOS and algo not in names:
        return None
    from .nc.algo import NC_CLASSES

    return NC_CLASSES[{v: k for k, v in names.items()}.get(algo, algo)]


def slot_factor(algo: str, env: Any) -> int:
    """The learner's ``num_timesteps`` per platoon step: an SB3 learner counts every agent slot,
    as :attr:`SharedPolicyVecEnv.slot_factor <sb3_cacc.wrappers.SharedPolicyVecEnv.slot_factor>`
    says (``N``); MATD3/MADDPG count platoon steps themselves (1). Replay capacity and
    ``learning_starts`` scale the same way."""
    return int(getattr(env, "slot_factor", env.n_agents)) if is_sb3(algo) else 1


def _action_noise(cfg: TrainConfig, action_dim: int) -> Any:
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    lr = cfg.learner
    if lr.noise_type == "none" or lr.noise_std == 0:
        return None
    mean, sigma = np.zeros(action_dim), np.full(action_dim, lr.noise_std)  # SB3 adds noise in [-1, 1] units
    if lr.noise_type == "normal":
        return NormalActionNoise(mean, sigma)
    return OrnsteinUhlenbeckActionNoise(mean, sigma)


def _schedule(rate: float | None, kind: str) -> Any:
    """A learning rate for SB3: the float, or ``rate · progress_remaining`` (``linear``)."""
    if rate is None or kind == "constant":
        return rate
    from stable_baselines3.common.utils import LinearSchedule

    return LinearSchedule(rate, 0.0, 1.0)


def build_model(cfg: TrainConfig, env: CACCVecEnv, verbose: int = 0) -> Any:
    """A fresh learner for ``cfg`` on ``env`` (step counts converted from platoon steps)."""
    if _nc_class(cfg.algo) is not None:  # the networked A2C family has its own config section
        from .nc.algo import build_from_config

        model = build_from_config(cfg, env, verbose)
        model._sb3_cacc_slot_factor = 1
        return model
    if is_sb3(cfg.algo):
        return build_sb3_model(cfg, env, verbose)
    lr = cfg.learner
    factor = slot_factor(cfg.algo, env)
    cls = algo_class(cfg.algo)
    policy_kwargs = dict(lr.policy_kwargs)
    if lr.net_arch is not None:
        policy_kwargs.setdefault("net_arch", lr.net_arch)
    kwargs: dict[str, Any] = dict(
        learning_rate=_schedule(lr.learning_rate, lr.lr_schedule), buffer_size=lr.buffer_size * factor,
        learning_starts=lr.learning_starts * factor, batch_size=lr.batch_size, tau=lr.tau, gamma=lr.gamma,
        train_freq=lr.train_freq, gradient_steps=lr.gradient_steps,
        action_noise=_action_noise(cfg, env.action_space.shape[0]), policy_delay=lr.policy_delay,
        target_policy_noise=lr.target_policy_noise, target_noise_clip=lr.target_noise_clip,
        policy_kwargs=policy_kwargs, seed=cfg.seed, device=lr.device, verbose=verbose,
        n_steps=resolve_n_steps(lr.n_steps, env),
    )
    if cfg.algo != "td3":
        kwargs.update(critic_learning_rate=_schedule(lr.critic_learning_rate, lr.lr_schedule), share_parameters=lr.share_parameters,
                      critic_action=lr.critic_action, reward_scale=lr.reward_scale, actor_reg=lr.actor_reg)
    model = cls(lr.policy, env, **kwargs)
    model._sb3_cacc_slot_factor = factor
    return model


def build_sb3_model(cfg: TrainConfig, env: Any, verbose: int = 0) -> Any:
    """A fresh SB3 learner (``cfg.algo`` of :data:`sb3_cacc.sb3_algos.SB3_ALGOS`) on the
    :class:`~sb3_cacc.wrappers.SharedPolicyVecEnv` ``env``: the LearnerConfig fields its
    constructor takes, then ``learner.algo_kwargs`` (:func:`sb3_cacc.sb3_algos.constructor_kwargs`)."""
    from .sb3_algos import constructor_kwargs

    lr = cfg.learner
    factor = slot_factor(cfg.algo, env)
    kwargs = constructor_kwargs(cfg.algo, lr, factor, _schedule(lr.learning_rate, lr.lr_schedule),
                                _action_noise(cfg, env.action_space.shape[0]), resolve_n_steps(lr.n_steps, env))
    model = algo_class(cfg.algo)(lr.policy, env, seed=cfg.seed, device=lr.device, verbose=verbose, **kwargs)
    model._sb3_cacc_slot_factor = factor
    return model


def model_metadata(model: Any, cfg: TrainConfig, env: CACCVecEnv) -> dict[str, Any]:
    """``sb3_cacc.json`` of an SB3 model, in the learner's format
    (:func:`sb3_cacc.matd3.serialization.model_metadata`; the policy as its alias and constructor
    keywords, :func:`sb3_cacc.sb3_algos.policy_description`) plus the run's ``train_config``."""
    from .matd3.serialization import FORMAT, encode_space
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


def save_model(model: Any, path: str | Path, cfg: TrainConfig, env: CACCVecEnv) -> None:
    """``model.save`` plus the sb3_cacc JSON (``sb3_cacc.json`` in the zip), atomically.

    MATD3/MADDPG write their JSON themselves; the SB3 learners get :func:`model_metadata`.
    """
    check_parameters(model)
    meta = model_metadata(model, cfg, env) if is_sb3(cfg.algo) else None

    def write(tmp: Path) -> None:
        model.save(tmp)
        with zipfile.ZipFile(tmp, "a") as zf:
            if meta is not None and METADATA_MEMBER not in zf.namelist():
                zf.writestr(METADATA_MEMBER, json.dumps(meta, indent=2))

    atomic_write_with(path, write, suffix=".zip")


def load_checkpoint(cfg: TrainConfig, run_dir: Path, env: CACCVecEnv, verbose: int = 0) -> Any:
    """The model and replay buffer of ``run_dir/checkpoints/latest.json`` (our own files: full load)."""
    latest = run_dir / "checkpoints" / "latest.json"
    if not latest.is_file():
        raise RunFolderError(f"{run_dir} has no checkpoint to resume from (checkpoints/latest.json is missing)")
    info = json.loads(latest.read_text())
    model = algo_class(cfg.algo).load(run_dir / "checkpoints" / info["model"], env=env, verbose=verbose,
                                      device=cfg.learner.device)
    buffer = run_dir / "checkpoints" / (info.get("replay_buffer") or "")  # none for on-policy learners
    if buffer.is_file():
        load_replay_buffer(model, buffer)  # the compact format, or an older full pickle
    model._sb3_cacc_slot_factor = slot_factor(cfg.algo, env)
    return model


# -- run folder ---------------------------------------------------------------------------

def versions() -> dict[str, str]:
    """Versions of the package and of what it runs on (``metadata.json``)."""
    import gymnasium
    import stable_baselines3
    import torch

    return {"sb3_cacc": __version__, "python": platform.python_version(), "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "numpy": np.__version__, "platform": platform.platform()}


def read_run_config(run_dir: str | Path) -> TrainConfig:
    """The :class:`TrainConfig` of a run folder (its ``config.yml``)."""
    path = Path(run_dir) / "config.yml"
    if not path.is_file():
        raise RunFolderError(f"{run_dir} is not a run folder (no config.yml)")
    return TrainConfig.from_dict(read_yaml(path))


def prepare_run_dir(out_dir: Path, cfg: TrainConfig, force: bool = False) -> None:
    """Refuse a folder that holds another run (or other files) unless ``force``; ``force`` removes
    the run files (:data:`RUN_ENTRIES`) only."""
    if out_dir.exists() and not out_dir.is_dir():
        raise RunFolderError(f"{out_dir} exists and is not a folder")
    if not out_dir.exists() or not any(out_dir.iterdir()):
        return
    if force:
        for name in RUN_ENTRIES:
            entry = out_dir / name
            if entry.is_dir():
                shutil.rmtree(entry)
            elif entry.exists():
                entry.unlink()
        return
    if (out_dir / "config.yml").is_file():
        try:
            old = read_run_config(out_dir)
        except (ValueError, OSError):
            old = None
        if old is not None and old.to_dict() == cfg.to_dict():
            raise RunFolderError(f"{out_dir} already holds this run; --resume {out_dir} continues it, "
                                 "--force starts it over")
        diff = _first_difference(old.to_dict(), cfg.to_dict()) if old is not None else "unreadable config.yml"
        raise RunFolderError(f"{out_dir} already holds a different run ({diff}); choose another --out or --force")
    raise RunFolderError(f"{out_dir} is not empty and holds no sb3_cacc run; choose another --out or --force")


def _first_difference(a: dict, b: dict, prefix: str = "") -> str:
    for key in list(a) + [k for k in b if k not in a]:
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            found = _first_difference(va, vb, f"{prefix}{key}.")
            if found:
                return found
        elif va != vb:
            return f"{prefix}{key}: {va!r} there, {vb!r} now"
    return ""


class RunFolder:
    """The files of one run; every write is atomic except the two append-only CSV logs."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.checkpoints = path / "checkpoints"
        self.started = time.strftime("%Y-%m-%dT%H:%M:%S%z")

    def start(self, cfg: TrainConfig, command: str | None, resume: bool) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        self.checkpoints.mkdir(exist_ok=True)
        if not resume:
            atomic_write_text(self.path / "config.yml", config_to_yaml(cfg))
        if command:
            old = (self.path / "command.txt").read_text() if resume and (self.path / "command.txt").exists() else ""
            atomic_write_text(self.path / "command.txt", old + command + "\n")
        self.write_metadata("running", None, cfg)

    def write_metadata(self, status: str, model: Any, cfg: TrainConfig, error: str | None = None) -> None:
        path = self.path / "metadata.json"
        meta = json.loads(path.read_text()) if path.exists() else {"created": self.started}
        meta.update(status=status, algo=cfg.algo, timesteps_requested=cfg.timesteps, versions=versions(),
                    last_start=self.started, updated=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        if model is not None:
            meta["num_timesteps"] = platoon_steps(model)
        if error is not None:
            meta["error"] = error
        else:
            meta.pop("error", None)
        atomic_write_json(path, meta)

    def checkpoint(self, model: Any, cfg: TrainConfig, env: CACCVecEnv, logs: list[Any]) -> None:
        """Model + replay buffer + ``latest.json`` (written last, so it names complete files only)."""
        steps = platoon_steps(model)
        name = f"model_{steps}_steps.zip"
        save_model(model, self.checkpoints / name, cfg, env)
        # the buffer of the previous checkpoint stays until latest.json names the new one
        off_policy = getattr(model, "replay_buffer", None) is not None  # on-policy learners keep no buffer
        latest = {"model": name, "replay_buffer": f"replay_buffer_{steps}_steps.pkl" if off_policy else None,
                  "num_timesteps": steps,
                  "sb3_num_timesteps": int(model.num_timesteps), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        if off_policy:
            atomic_save_replay_buffer(model, self.checkpoints / latest["replay_buffer"])
        for log in logs:
            log.flush()
        atomic_write_json(self.checkpoints / "latest.json", latest)
        for old in self.checkpoints.glob("replay_buffer_*_steps.pkl"):
            if old.name != latest["replay_buffer"]:
                old.unlink()
        if cfg.checkpoint_keep:
            models = sorted(self.checkpoints.glob("model_*_steps.zip"), key=_checkpoint_steps)
            for old in models[: -cfg.checkpoint_keep]:
                if old.name != name:
                    old.unlink()


def _checkpoint_steps(path: Path) -> int:
    """The platoon steps in a checkpoint's name (``model_<steps>_steps.zip``)."""
    try:
        return int(path.name.split("_")[1])
    except (IndexError, ValueError):
        return -1


def finished_steps(run_dir: str | Path, timesteps: int) -> int | None:
    """The platoon steps of ``run_dir`` if it finished at or beyond ``timesteps``, else ``None``."""
    run_dir = Path(run_dir)
    try:
        meta = json.loads((run_dir / "metadata.json").read_text())
    except (OSError, ValueError):
        return None
    steps = meta.get("num_timesteps")
    if meta.get("status") == "finished" and isinstance(steps, int) and steps >= timesteps \
            and (run_dir / "model.zip").is_file():
        return steps
    return None


# -- training -----------------------------------------------------------------------------

def run_warm_start(model: Any, cfg: TrainConfig) -> dict[str, Any]:
    """:func:`sb3_cacc.warm_start.warm_start` of ``model`` with ``cfg.warm_start``'s teacher and budget."""
    from .controllers import make_controller
    from .warm_start import warm_start

    ws = cfg.warm_start
    teacher = make_controller(ws.controller, **ws.controller_kwargs)
    stats = warm_start(model, teacher, steps=ws.steps, noise_std=ws.noise_std, actor_steps=ws.actor_steps,
                       critic_steps=ws.critic_steps, batch_size=cfg.learner.batch_size,
                       learning_rate=ws.learning_rate, q_weight=ws.q_weight, seed=cfg.seed)
    return dict(stats, teacher=repr(teacher))


def evaluate_model(model: Any, cfg: TrainConfig, n_episodes: int, seed: int | None = None) -> dict[str, Any]:
    """:func:`sb3_cacc.evaluation.evaluate` of ``model`` on the training env with the preset's own
    reward (:func:`~sb3_cacc.envs.config.scoring_env_kwargs`: no reward overrides, shaping or
    collision cost-to-go), as ``sb3_cacc evaluate`` scores it. The periodic evaluation (and so
    ``best_model.zip``) and ``final_eval.json`` use it; the tuner's pruning callback can too.
    """
    return evaluate(model, n_episodes=n_episodes, seed=cfg.eval_seed if seed is None else seed,
                    n_platoons=min(n_episodes, 50), **scoring_env_kwargs(cfg.env.env_kwargs()))


@contextlib.contextmanager
def _no_sigint() -> Any:
    """Let a save finish even if Ctrl-C is pressed again or SIGTERM arrives (main thread only)."""
    try:
        old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _raise_interrupted(signum: int, frame: Any) -> None:
    raise TrainingInterrupted(signum)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Any:
    """SIGTERM (what schedulers and ``timeout`` send) stops training as Ctrl-C does (main thread only)."""
    try:
        old = signal.signal(signal.SIGTERM, _raise_interrupted)
    except ValueError:  # not the main thread: SIGTERM keeps its handler
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def train(cfg: TrainConfig, out_dir: str | Path | None = None, callbacks: list | None = None,
          progress_bar: bool = False, verbose: int = 0, resume: bool = False, *, force: bool = False,
          command: str | None = None) -> Any:
    """Train ``cfg.algo`` for ``cfg.timesteps`` platoon steps and return the model.

    :param cfg: the resolved config (:func:`sb3_cacc.run_config.load_train_config`).
    :param out_dir: run folder to write (layout in the module docstring); ``None`` = nothing on disk,
        no periodic evaluation or checkpoints.
    :param callbacks: extra SB3 callbacks, appended to the list (after evaluation/checkpoints, so a
        pruning callback sees ``eval_log.csv`` up to date); :func:`sb3_cacc.callbacks.platoon_steps`
        gives their ``self.model``'s progress in platoon steps, :func:`evaluate_model` evaluates it.
        A callback returning False stops training early (the run is then saved as finished).
    :param progress_bar: show a tqdm bar over platoon steps with live reward / collision rate.
    :param verbose: SB3 verbosity (1 also prints SB3's tables).
    :param resume: continue ``out_dir``'s run from ``checkpoints/latest.json`` (model, replay buffer,
        counters) up to ``cfg.timesteps``; ``cfg`` must equal the run's config except ``timesteps``.
    :param force: start over in an ``out_dir`` that holds another run.
    :param command: the command line to record in ``command.txt``.
    :raises KeyboardInterrupt: Ctrl-C, or :class:`TrainingInterrupted` for SIGTERM, after saving
        ``model.zip`` and a checkpoint (status ``interrupted``).
    :raises TrainingDivergedError: a NaN/inf appeared; the last checkpoint is left as it was.
    :raises RunFolderError: ``out_dir`` holds another run, or there is nothing to resume.

    Resuming a run that already finished at ``cfg.timesteps`` or beyond changes no file and
    returns its ``model.zip``.
    """
    cfg.validate()
    with _sigterm_as_interrupt():
        return _train(cfg, out_dir, callbacks, progress_bar, verbose, resume, force, command)


def _train(cfg: TrainConfig, out_dir: str | Path | None, callbacks: list | None, progress_bar: bool, verbose: int,
           resume: bool, force: bool, command: str | None) -> Any:
    run = None
    if out_dir is not None:
        out_dir = Path(out_dir)
        if resume:
            old = read_run_config(out_dir)
            if dict(old.to_dict(), timesteps=0) != dict(cfg.to_dict(), timesteps=0):
                raise RunFolderError(f"cannot resume {out_dir} with another config "
                                     f"({_first_difference(old.to_dict(), cfg.to_dict())})")
        else:
            prepare_run_dir(out_dir, cfg, force=force)
        run = RunFolder(out_dir)
    elif resume:
        raise ValueError("resume=True needs the run folder (out_dir)")

    if resume and finished_steps(out_dir, cfg.timesteps) is not None:  # nothing to do, nothing written
        env = make_train_env(cfg)
        model = algo_class(cfg.algo).load(out_dir / "model.zip", env=env, device=cfg.learner.device)
        model._sb3_cacc_slot_factor = slot_factor(cfg.algo, env)
        return model
    if resume:  # a write killed half-way leaves its temporary file behind
        for folder in (out_dir, out_dir / "checkpoints"):
            if folder.is_dir():
                remove_stale_temporaries(folder)
    start_steps = 0
    if resume:
        start_steps = json.loads((out_dir / "checkpoints" / "latest.json").read_text())["num_timesteps"] \
            if (out_dir / "checkpoints" / "latest.json").is_file() else 0
    env = make_train_env(cfg, seed=cfg.seed + start_steps)
    model = load_checkpoint(cfg, out_dir, env, verbose) if resume else build_model(cfg, env, verbose)
    start_steps = platoon_steps(model)
    warm = None
    if cfg.warm_start.enabled and not resume:
        warm = run_warm_start(model, cfg)
        if run is not None:
            atomic_write_json(out_dir / "warm_start.json", warm)
    if run is not None:
        run.start(cfg, command, resume)
        if cfg.timesteps != read_run_config(out_dir).timesteps:
            atomic_write_text(out_dir / "config.yml", config_to_yaml(cfg))
        for log in ("eval_log.csv", "train_log.csv", "diagnostics.csv"):
            truncate_csv(out_dir / log, start_steps)
        from stable_baselines3.common.logger import configure

        model.set_logger(configure(str(out_dir / "tb"), ["stdout", "tensorboard"] if verbose else ["tensorboard"]))

    episode_log = EpisodeLog(env.n_agents, env.config.preset.horizon,
                             out_dir / "train_log.csv" if run is not None else None)
    cb_list: list[Any] = [FiniteGuard(), episode_log]
    eval_cb = None
    if run is not None:
        if cfg.eval_freq:
            eval_cb = PeriodicEval(lambda m: evaluate_model(m, cfg, cfg.eval_episodes), cfg.eval_freq,
                                   out_dir / "eval_log.csv", out_dir / "best_model.zip",
                                   eval_at_start=warm is not None,  # the cloned policy is a candidate too
                                   save_fn=lambda m, path: save_model(m, path, cfg, env))
            cb_list.append(eval_cb)
        if cfg.checkpoint_freq:
            cb_list.append(Checkpointer(lambda: run.checkpoint(model, cfg, env, [episode_log]),
                                        cfg.checkpoint_freq))
        if cfg.log_freq:
            cb_list.append(DiagnosticsLog(cfg.log_freq, out_dir / "diagnostics.csv"))
    cb_list += list(callbacks or [])
    bar = ProgressBar(cfg.timesteps, episode_log, eval_cb) if progress_bar else None
    if bar is not None:
        cb_list.append(bar)

    remaining = cfg.timesteps - start_steps
    try:
        if remaining > 0:
            factor = model._sb3_cacc_slot_factor
            # The logger is dumped by DiagnosticsLog every log_freq platoon steps (SB3's log_interval
            # counts episodes, which are 600 steps long here).
            model.learn(total_timesteps=remaining * factor, callback=cb_list, reset_num_timesteps=not resume,
                        log_interval=None if run is not None and cfg.log_freq else (4 if verbose else None))
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
        if run is not None:
            with _no_sigint():
                episode_log.flush()
                save_model(model, out_dir / "model.zip", cfg, env)
                run.checkpoint(model, cfg, env, [episode_log])
                run.write_metadata("interrupted", model, cfg)
        raise
    except (TrainingDivergedError, FloatingPointError) as exc:  # MATD3 raises FloatingPointError
        if bar is not None:
            bar.close()
        if run is not None:
            run.write_metadata("failed", model, cfg, error=str(exc))
        if isinstance(exc, TrainingDivergedError):
            raise
        raise TrainingDivergedError(str(exc)) from exc
    finally:
        episode_log._on_training_end()
    if bar is not None:
        bar.close()
    if run is not None:
        with _no_sigint():
            save_model(model, out_dir / "model.zip", cfg, env)
            run.checkpoint(model, cfg, env, [episode_log])
        if cfg.final_eval_episodes:
            metrics = evaluate_model(model, cfg, cfg.final_eval_episodes)
            metrics["settings"] = _jsonable(dict(scoring_env_kwargs(cfg.env.env_kwargs()), reward_shaping=False))
            metrics["num_timesteps"] = platoon_steps(model)
            atomic_write_json(out_dir / "final_eval.json", metrics)
        run.write_metadata("finished", model, cfg)
    return model


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


__all__ = ["train", "build_model", "build_sb3_model", "make_train_env", "evaluate_model", "save_model",
           "model_metadata", "read_run_config", "finished_steps", "RunFolderError", "TrainingDivergedError",
           "TrainingInterrupted", "METADATA_MEMBER", "platoon_steps"]
