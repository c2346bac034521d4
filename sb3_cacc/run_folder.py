"""The run folder of :func:`sb3_cacc.training.train` (the rl-baselines3-zoo's habits).

Layout (every write atomic except the two append-only CSV logs)::

    RUN/
      config.yml          resolved TrainConfig (load with read_run_config)
      command.txt         the command line that started (or resumed) the run, one per line
      metadata.json       status (running / interrupted / finished / failed), platoon steps,
                          package, python, torch, SB3, numpy versions, start / end times
      model.zip           the final model (or the model at the interruption), with sb3_cacc metadata
      best_model.zip      the model of the best periodic evaluation
      checkpoints/        model_<steps>_steps.zip (the last ``checkpoint_keep``), replay_buffer_<steps>_steps.pkl
                          (filled rows only, gzip: the process's first checkpoint holds the whole
                          buffer, each later one the rows added since; ``latest.json``'s
                          ``replay_buffer_chain`` lists them) and latest.json (the checkpoint --resume
                          continues from)
      tb/                 TensorBoard logs: SB3's and the learner's scalars every log_freq platoon steps, eval/*
      eval_log.csv        periodic evaluations: timesteps (platoon steps), mean_reward, collisions, ...
      train_log.csv       every finished training episode: timesteps, platoon, reward, length, collision
      diagnostics.csv     every log_freq platoon steps: critic/actor loss, Q mean per agent, actor
                          saturation per action dimension, filter override rate, training collision rate
      final_eval.json     the final evaluation (sb3_cacc.evaluation.evaluate's metrics + settings)
      warm_start.json     with a warm start: demonstration steps and return, cloning loss, seconds
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import shutil
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .model_io import algo_class, save_model
from .run_config import TrainConfig, config_to_yaml, read_yaml
from .steps import platoon_steps, slot_factor
from .utils import atomic_save_replay_buffer, atomic_write_json, atomic_write_text, load_replay_buffer, process_exists

RUN_ENTRIES = ("config.yml", "command.txt", "metadata.json", "model.zip", "best_model.zip", "checkpoints", "tb",
               "eval_log.csv", "train_log.csv", "diagnostics.csv", "final_eval.json", "curves.png", "warm_start.json")
"""What a run folder may hold (``--force`` removes exactly these)."""


class RunFolderError(ValueError):
    """The output folder cannot take this run (holds another run, or no run to resume)."""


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
        diff = first_difference(old.to_dict(), cfg.to_dict()) if old is not None else "unreadable config.yml"
        raise RunFolderError(f"{out_dir} already holds a different run ({diff}); choose another --out or --force")
    raise RunFolderError(f"{out_dir} is not empty and holds no sb3_cacc run; choose another --out or --force")


def continuation(out_dir: str | Path, cfg: TrainConfig) -> str:
    """How a resumable start of ``cfg`` in ``out_dir`` goes on: what ``sb3_cacc train --resume-if-exists``
    and ``scripts/reproduce_paper.py``'s grid cells do, so one cell's command can be run again after
    any stop (Ctrl-C, SIGTERM, SIGKILL, an error) and never trains a finished run twice.

    - ``"start"``: no folder, or an empty one;
    - ``"done"``: this run finished at ``cfg.timesteps`` platoon steps or more: nothing to do;
    - ``"resume"``: this run (the same config, ``timesteps`` aside), unfinished: interrupted, or killed
      (status still ``running``, its process gone): it continues from its last checkpoint (from step 0
      without one), as ``--resume``;
    - ``"restart"``: this run failed (an error; started over, as ``--force``), or a start killed before
      it wrote ``metadata.json`` left run files only.

    :raises RunFolderError: the folder holds a different run or other files, or a live process on this
        host trains it (``metadata.json``: status ``running`` with its ``pid`` and ``host``).
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise RunFolderError(f"{out_dir} exists and is not a folder")
    if not out_dir.exists() or not any(out_dir.iterdir()):
        return "start"
    if not (out_dir / "config.yml").is_file():
        if all(p.name in RUN_ENTRIES for p in out_dir.iterdir()):
            return "restart"  # killed before config.yml: e.g. during the warm start
        raise RunFolderError(f"{out_dir} is not empty and holds no sb3_cacc run; choose another --out or --force")
    try:
        old = read_run_config(out_dir).to_dict()
    except (ValueError, OSError):
        raise RunFolderError(f"{out_dir} holds an unreadable config.yml; choose another --out or --force") from None
    if dict(old, timesteps=0) != dict(cfg.to_dict(), timesteps=0):
        raise RunFolderError(f"{out_dir} already holds a different run ({first_difference(old, cfg.to_dict())}); "
                             "choose another --out or --force")
    try:
        meta = json.loads((out_dir / "metadata.json").read_text())
    except (OSError, ValueError):
        return "restart"  # killed between config.yml and metadata.json
    status = meta.get("status")
    if finished_steps(out_dir, cfg.timesteps) is not None:
        return "done"
    if status == "failed":
        return "restart"
    if status == "running" and meta.get("host") == platform.node() and _alive(meta.get("pid")):
        raise RunFolderError(f"{out_dir} is being trained by process {meta['pid']} on this host (metadata.json: "
                             "running); wait for it, or stop it and run again")
    return "resume"


def _alive(pid: Any) -> bool:
    """Whether ``pid`` is a live process other than this one."""
    return isinstance(pid, int) and pid > 0 and pid != os.getpid() and process_exists(pid)


def first_difference(a: dict, b: dict, prefix: str = "") -> str:
    for key in list(a) + [k for k in b if k not in a]:
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            found = first_difference(va, vb, f"{prefix}{key}.")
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
        # the replay-buffer files this process's last checkpoint wrote, (name, first row, end row),
        # and the id of the buffer they hold (:meth:`_buffer_chain`)
        self._chain: tuple[list[tuple[str, int, int]], int] | None = None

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
        """``metadata.json`` with ``status``; while ``running`` it names the process (``pid``, ``host``),
        so that a reader can tell a live run from one killed without a chance to say so (SIGKILL)."""
        path = self.path / "metadata.json"
        meta = json.loads(path.read_text()) if path.exists() else {"created": self.started}
        meta.update(status=status, algo=cfg.algo, timesteps_requested=cfg.timesteps, versions=versions(),
                    last_start=self.started, updated=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        if status == "running":
            meta.update(pid=os.getpid(), host=platform.node())
        else:
            meta.pop("pid", None)
            meta.pop("host", None)
        if model is not None:
            meta["num_timesteps"] = platoon_steps(model)
        if error is not None:
            meta["error"] = error
        else:
            meta.pop("error", None)
        atomic_write_json(path, meta)

    def checkpoint(self, model: Any, cfg: TrainConfig, env: Any, logs: list[Any]) -> None:
        """Model + replay buffer + ``latest.json`` (written last, so it names complete files only)."""
        steps = platoon_steps(model)
        name = f"model_{steps}_steps.zip"
        save_model(model, self.checkpoints / name, cfg, env)
        # the buffer files of the previous checkpoint stay until latest.json names the new ones
        buffer = getattr(model, "replay_buffer", None)  # on-policy learners keep none
        latest: dict[str, Any] = {"model": name, "replay_buffer": None, "num_timesteps": steps,
                                  "sb3_num_timesteps": int(model.num_timesteps),
                                  "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        chain: list[str] = []
        if buffer is not None:
            buffer_name = latest["replay_buffer"] = f"replay_buffer_{steps}_steps.pkl"
            parts = self._buffer_chain(buffer, buffer_name)
            start = parts[-1][2] if parts else 0
            parts.append((buffer_name, start, atomic_save_replay_buffer(model, self.checkpoints / buffer_name, start)))
            chain = [part[0] for part in parts]
            if len(chain) > 1:  # the buffer is these files in order: a full one, then the rows each checkpoint added
                latest["replay_buffer_chain"] = chain
            self._chain = (parts, id(buffer))
        for log in logs:
            log.flush()
        atomic_write_json(self.checkpoints / "latest.json", latest)
        for old in self.checkpoints.glob("replay_buffer_*_steps.pkl"):
            if old.name not in chain:
                old.unlink()
        if cfg.checkpoint_keep:
            models = sorted(self.checkpoints.glob("model_*_steps.zip"), key=checkpoint_file_steps)
            for old in models[: -cfg.checkpoint_keep]:
                if old.name != name:
                    old.unlink()

    def _buffer_chain(self, buffer: Any, name: str) -> list[tuple[str, int, int]]:
        """The buffer files ``(name, first row, end row)`` that the checkpoint file ``name`` extends:
        the chain this process saved last (less ``name`` itself, when a checkpoint of the same step is
        written again), while the buffer (the same object) is not full and has only grown since;
        else none, a whole file (every process's first checkpoint, a full buffer that wraps)."""
        if self._chain is None or buffer.full:
            return []
        parts, owner = self._chain
        parts = [part for part in parts if part[0] != name]
        if owner != id(buffer) or not parts or parts[-1][2] > buffer.pos \
                or not all((self.checkpoints / part[0]).is_file() for part in parts):
            return []
        return parts


def checkpoint_file_steps(path: Path) -> int:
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


def last_logged_step(run_dir: str | Path) -> int:
    """The largest ``timesteps`` any log of ``run_dir`` reached (``train_log.csv``, written a row per
    finished episode; ``eval_log.csv``, ``diagnostics.csv``); 0 without any."""
    from .callbacks import read_csv

    reached = 0
    for name in ("train_log.csv", "eval_log.csv", "diagnostics.csv"):
        with contextlib.suppress(OSError, ValueError, KeyError):
            rows = read_csv(Path(run_dir) / name)
            reached = max([reached] + [int(float(r["timesteps"])) for r in rows if r.get("timesteps")])
    return reached


def checkpoint_steps(run_dir: str | Path) -> int | None:
    """The platoon steps of ``run_dir``'s last checkpoint (``checkpoints/latest.json``), ``None`` without one."""
    try:
        return int(json.loads((Path(run_dir) / "checkpoints" / "latest.json").read_text())["num_timesteps"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def resume_notes(run_dir: str | Path) -> list[str]:
    """What ``--resume`` says before it continues ``run_dir``: that the last process was killed
    (status still ``running``: SIGKILL, out of memory, power loss) and how many platoon steps it
    trained past the last checkpoint, which are trained again; that there is no checkpoint yet
    and the run starts again from step 0."""
    run_dir = Path(run_dir)
    try:
        meta = json.loads((run_dir / "metadata.json").read_text())
    except (OSError, ValueError):
        meta = {}
    at = checkpoint_steps(run_dir)
    notes = []
    if meta.get("status") == "running":
        who = f" (pid {meta['pid']} on {meta.get('host', '?')})" if "pid" in meta else ""
        reached = last_logged_step(run_dir)
        lost = max(0, reached - (at or 0))
        notes.append(f"the last process{who} stopped without saving (killed: SIGKILL, out of memory?); its logs "
                     f"reach {reached} platoon steps, the last checkpoint {at or 0}: {lost} platoon steps are lost "
                     "and trained again")
    if at is None:
        notes.append("no checkpoint yet (the first comes at checkpoint_freq platoon steps): the run starts again "
                     "from step 0 in the same folder")
    return notes


def load_checkpoint(cfg: TrainConfig, run_dir: Path, env: Any, verbose: int = 0) -> Any:
    """The model and replay buffer of ``run_dir/checkpoints/latest.json`` (our own files: full load)."""
    latest = run_dir / "checkpoints" / "latest.json"
    if not latest.is_file():
        raise RunFolderError(f"{run_dir} has no checkpoint to resume from (checkpoints/latest.json is missing)")
    info = json.loads(latest.read_text())
    cls: Any = algo_class(cfg.algo)  # every learner class has SB3's classmethod load
    model = cls.load(run_dir / "checkpoints" / info["model"], env=env, verbose=verbose, device=cfg.learner.device)
    name = info.get("replay_buffer")  # none for on-policy learners
    paths = [run_dir / "checkpoints" / n for n in info.get("replay_buffer_chain", [name] if name else [])]
    if paths and all(p.is_file() for p in paths):
        what = str(paths[0]) if len(paths) == 1 else f"{paths[0].parent}/{paths[0].name} … {paths[-1].name}"
        try:
            load_replay_buffer(model, paths)  # the compact format (one file or a chain), or an older full pickle
        except Exception as exc:  # unpickling a damaged file can raise almost anything
            raise RunFolderError(f"the replay buffer {what} is unreadable ({type(exc).__name__}: "
                                 f"{' '.join(str(exc).split())[:120]}); delete it to resume with an empty buffer "
                                 f"(refilled by learning_starts random steps), or --force to start the run "
                                 "over") from None
    elif name and getattr(model, "replay_buffer", None) is not None:
        # A run folder copied without its buffer (e.g. an archived run): refill the buffer as a
        # fresh run does, learning_starts platoon steps of random actions, before training again.
        missing = ", ".join(p.name for p in paths if not p.is_file())
        warnings.warn(f"{run_dir}: the replay buffer {missing} is missing; resuming with an empty buffer that "
                      f"{cfg.learner.learning_starts} platoon steps of random actions refill first", stacklevel=2)
        model.learning_starts = model.num_timesteps + cfg.learner.learning_starts * slot_factor(model, env)
    return model


__all__ = ["RunFolder", "RunFolderError", "RUN_ENTRIES", "read_run_config", "prepare_run_dir", "continuation",
           "finished_steps", "load_checkpoint", "first_difference", "versions", "resume_notes", "checkpoint_steps",
           "last_logged_step", "checkpoint_file_steps"]
