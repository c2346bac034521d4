"""Training from a :class:`~sb3_cacc.run_config.TrainConfig`, with an optional run folder.

:func:`train` is the one entry point the CLI (``sb3_cacc train``) and the tuner use. With an
``out_dir`` it writes a run folder (layout: :mod:`sb3_cacc.run_folder`). The learner comes from
:mod:`sb3_cacc.model_io` (build, save, load), the callbacks from :mod:`sb3_cacc.callbacks`.

``timesteps`` everywhere are platoon steps (:mod:`sb3_cacc.steps`). SB3's learn loop moves
``n_platoons`` platoon steps at a time, so a run ends at the first multiple of ``n_platoons`` at
or above ``cfg.timesteps``.
"""

from __future__ import annotations

import contextlib
import json
import signal
from pathlib import Path
from typing import Any

import numpy as np

from .callbacks import (Checkpointer, DiagnosticsLog, EpisodeLog, FiniteGuard, PeriodicEval, ProgressBar,
                        truncate_csv)
from .common.guards import TrainingDivergedError
from .envs import make_vec_env
from .envs.config import scoring_env_kwargs
from .evaluation import evaluate
from .model_io import algo_class, build_model, init_from_model, read_metadata, save_model
from .run_config import TrainConfig, config_to_yaml
from .run_folder import (RunFolder, RunFolderError, finished_steps, first_difference, load_checkpoint,
                         prepare_run_dir, read_run_config)
from .registry import learner, names, or_list
from .steps import platoon_steps, slot_factor
from .utils import atomic_write_json, atomic_write_text, remove_stale_temporaries


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped by a signal (SIGINT = Ctrl-C, or SIGTERM from a scheduler or ``timeout``),
    after the model and a checkpoint were saved. ``signum`` is the signal's number."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


# -- environment ------------------------------------------------------------------------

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
    spec = learner(cfg.algo)
    if env.config.varying_size and not spec.masks_absent_agents:
        raise ValueError(f"env.randomize.n_vehicles (platoons smaller than their slots) needs a learner that masks "
                         f"absent agents: {or_list(names(masks_absent_agents=True))}, not {cfg.algo}; fix the size "
                         f"for {cfg.algo}")
    if spec.family == "sb3":
        from .wrappers import SharedPolicyVecEnv

        return SharedPolicyVecEnv(env)
    return env


# -- training -----------------------------------------------------------------------------

def run_warm_start(model: Any, cfg: TrainConfig) -> dict[str, Any]:
    """:func:`sb3_cacc.warm_start.warm_start` of ``model`` with ``cfg.warm_start``'s teacher and budget."""
    from .controllers import make_controller
    from .warm_start import warm_start

    ws = cfg.warm_start
    if ws.controller is None:
        raise ValueError("warm_start.controller is not set: name the teacher (predictive, linear or ovm)")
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
        pruning callback sees ``eval_log.csv`` up to date); :func:`sb3_cacc.steps.platoon_steps`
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

    A run killed before its first checkpoint (SIGKILL: no chance to save) resumes from step 0 in
    its folder, with its config; :func:`sb3_cacc.run_folder.resume_notes` says so, and how many
    platoon steps a killed run loses.

    Resuming a run that already finished at ``cfg.timesteps`` or beyond changes no file and
    returns its ``model.zip``.
    """
    cfg.validate()
    with _sigterm_as_interrupt():
        return _train(cfg, out_dir, callbacks, progress_bar, verbose, resume, force, command)


def _train(cfg: TrainConfig, out_dir: str | Path | None, callbacks: list | None, progress_bar: bool, verbose: int,
           resume: bool, force: bool, command: str | None) -> Any:
    run: RunFolder | None = None
    # A missing or broken init_model fails before the run folder is made.
    init_from = (cfg.init_model, read_metadata(cfg.init_model)) if cfg.init_model is not None and not resume else None
    if out_dir is not None:
        folder = Path(out_dir)
        if resume:
            old = read_run_config(folder)
            if dict(old.to_dict(), timesteps=0) != dict(cfg.to_dict(), timesteps=0):
                raise RunFolderError(f"cannot resume {folder} with another config "
                                     f"({first_difference(old.to_dict(), cfg.to_dict())})")
        else:
            prepare_run_dir(folder, cfg, force=force)
        run = RunFolder(folder)
    elif resume:
        raise ValueError("resume=True needs the run folder (out_dir)")

    start_steps = 0
    from_checkpoint = False  # a resume with a checkpoint; without one (killed before it) the run starts again
    if resume and run is not None:
        if finished_steps(run.path, cfg.timesteps) is not None:  # nothing to do, nothing written
            cls: Any = algo_class(cfg.algo)  # every learner class has SB3's classmethod load
            return cls.load(run.path / "model.zip", env=make_train_env(cfg), device=cfg.learner.device)
        for stale in (run.path, run.checkpoints):  # a write killed half-way leaves its temporary file behind
            if stale.is_dir():
                remove_stale_temporaries(stale)
        latest = run.checkpoints / "latest.json"
        from_checkpoint = latest.is_file()
        start_steps = json.loads(latest.read_text())["num_timesteps"] if from_checkpoint else 0
        if not from_checkpoint and cfg.init_model is not None:
            init_from = (cfg.init_model, read_metadata(cfg.init_model))
    env = make_train_env(cfg, seed=cfg.seed + start_steps)
    model = load_checkpoint(cfg, run.path, env, verbose) if from_checkpoint and run is not None else \
        build_model(cfg, env, verbose)
    if init_from is not None:  # fine-tuning (a resumed run has its own checkpoint)
        init_from_model(model, *init_from)
    start_steps = platoon_steps(model)
    warm = None
    if cfg.warm_start.enabled and not from_checkpoint:
        warm = run_warm_start(model, cfg)
        if run is not None:
            atomic_write_json(run.path / "warm_start.json", warm)
    if run is not None:
        run.start(cfg, command, resume)
        if cfg.timesteps != read_run_config(run.path).timesteps:
            atomic_write_text(run.path / "config.yml", config_to_yaml(cfg))
        for log in ("eval_log.csv", "train_log.csv", "diagnostics.csv"):
            truncate_csv(run.path / log, start_steps)
        from stable_baselines3.common.logger import configure

        model.set_logger(configure(str(run.path / "tb"), ["stdout", "tensorboard"] if verbose else ["tensorboard"]))

    episode_log = EpisodeLog(env.n_agents, env.config.preset.horizon,
                             run.path / "train_log.csv" if run is not None else None)
    cb_list: list[Any] = [FiniteGuard(), episode_log]
    eval_cb = None
    if run is not None:
        here = run  # not Optional inside the lambdas
        if cfg.eval_freq:
            eval_cb = PeriodicEval(lambda m: evaluate_model(m, cfg, cfg.eval_episodes), cfg.eval_freq,
                                   here.path / "eval_log.csv", here.path / "best_model.zip",
                                   eval_at_start=warm is not None,  # the cloned policy is a candidate too
                                   save_fn=lambda m, path: save_model(m, path, cfg, env))
            cb_list.append(eval_cb)
        if cfg.checkpoint_freq:
            cb_list.append(Checkpointer(lambda: here.checkpoint(model, cfg, env, [episode_log]),
                                        cfg.checkpoint_freq))
        if cfg.log_freq:
            cb_list.append(DiagnosticsLog(cfg.log_freq, here.path / "diagnostics.csv"))
    cb_list += list(callbacks or [])
    bar = ProgressBar(cfg.timesteps, episode_log, eval_cb) if progress_bar else None
    if bar is not None:
        cb_list.append(bar)

    remaining = cfg.timesteps - start_steps
    try:
        if remaining > 0:
            factor = slot_factor(model)
            # The logger is dumped by DiagnosticsLog every log_freq platoon steps (SB3's log_interval
            # counts episodes, which are 600 steps long here).
            model.learn(total_timesteps=remaining * factor, callback=cb_list, reset_num_timesteps=not from_checkpoint,
                        log_interval=None if run is not None and cfg.log_freq else (4 if verbose else None))
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
        if run is not None:
            with _no_sigint():
                episode_log.flush()
                save_model(model, run.path / "model.zip", cfg, env)
                run.checkpoint(model, cfg, env, [episode_log])
                run.write_metadata("interrupted", model, cfg)
        raise
    except FloatingPointError as exc:  # the NaN guard's TrainingDivergedError, or NumPy/torch's own
        if bar is not None:
            bar.close()
        if run is not None:
            run.write_metadata("failed", model, cfg, error=str(exc))
        if isinstance(exc, TrainingDivergedError):
            raise
        raise TrainingDivergedError(str(exc)) from exc
    except Exception as exc:  # any other error: the run is not "running" any more
        if bar is not None:
            bar.close()
        if run is not None:
            run.write_metadata("failed", model, cfg, error=_error_line(exc))
        raise
    finally:
        episode_log._on_training_end()
    if bar is not None:
        bar.close()
    if run is not None:
        try:
            _finish(run, model, cfg, env, episode_log)
        except KeyboardInterrupt:  # during the final evaluation: model.zip and the checkpoint are saved
            run.write_metadata("interrupted", model, cfg)
            raise
        except Exception as exc:
            run.write_metadata("failed", model, cfg, error=_error_line(exc))
            raise
    return model


def _finish(run: RunFolder, model: Any, cfg: TrainConfig, env: Any, episode_log: EpisodeLog) -> None:
    """The end of a run: ``model.zip``, a last checkpoint, ``final_eval.json``, status ``finished``."""
    with _no_sigint():
        save_model(model, run.path / "model.zip", cfg, env)
        run.checkpoint(model, cfg, env, [episode_log])
    if cfg.final_eval_episodes:
        metrics = evaluate_model(model, cfg, cfg.final_eval_episodes)
        metrics["settings"] = _jsonable(scoring_env_kwargs(cfg.env.env_kwargs()))
        metrics["num_timesteps"] = platoon_steps(model)
        atomic_write_json(run.path / "final_eval.json", metrics)
    run.write_metadata("finished", model, cfg)


def _error_line(exc: BaseException) -> str:
    """``metadata.json``'s ``error``: the exception's type and first line."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


__all__ = ["train", "make_train_env", "train_env_kwargs", "evaluate_model", "run_warm_start", "RunFolderError",
           "TrainingDivergedError", "TrainingInterrupted"]
