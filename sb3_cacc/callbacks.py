"""Training callbacks of :func:`sb3_cacc.training.train`: episode log, periodic evaluation,
checkpoints, a non-finite guard and a progress bar with live reward and collision rate.

SB3 counts ``num_timesteps`` in VecEnv slots; every callback here speaks **platoon steps**
(:func:`platoon_steps`), the paper's unit.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from .common.guards import TrainingDivergedError, is_finite
from .steps import PlatoonProgressBarCallback, platoon_steps  # noqa: F401 (the bar: re-exported)
from .steps import PlatoonStepCallback as _PlatoonCallback
from .utils import atomic_save_model

EVAL_FIELDS = ("timesteps", "mean_reward", "reward_std", "collisions", "episodes", "collision_rate",
               "avg_headway", "avg_velocity", "wall_time", "speed_amplification", "gap_error_last10")
"""Columns of ``eval_log.csv`` (``timesteps`` in platoon steps, ``wall_time`` in s since the start;
string stability and the standing gap error of :func:`~sb3_cacc.evaluation.evaluate` last: a log
started before they existed keeps its own columns)."""
EPISODE_FIELDS = ("timesteps", "platoon", "reward", "length", "collision")
"""Columns of ``train_log.csv``: one row per finished training episode of one platoon; ``reward``
is the platoon's ``(1/T) Σ_t Σ_i r_i`` over the executed steps (shaping included, no frozen fill)."""


class EpisodeLog(_PlatoonCallback):
    """Collect each finished platoon episode (``infos[k]["episode"]`` of its slots) into
    ``train_log.csv`` and keep the recent ones for the progress bar."""

    def __init__(self, n_agents: int, horizon: int, path: Path | None = None, window: int = 100) -> None:
        super().__init__()
        self.n_agents, self.horizon, self.path = n_agents, horizon, path
        self.recent: deque[tuple[float, bool]] = deque(maxlen=window)
        self._file: Any = None  # the open train_log.csv while training
        self._writer: Any = None

    def _on_training_start(self) -> None:
        if self.path is not None:
            new = not self.path.exists()
            self._file = open(self.path, "a", newline="")
            self._writer = csv.writer(self._file)
            if new:
                self._writer.writerow(EPISODE_FIELDS)

    def _on_step(self) -> bool:
        infos, n = self.locals.get("infos") or [], self.n_agents
        for start in range(0, len(infos), n):
            ep = infos[start].get("episode")
            if ep is None:
                continue
            reward = sum(infos[k]["episode"]["r"] for k in range(start, start + n)) / self.horizon
            collision = not infos[start].get("TimeLimit.truncated", False)
            self.recent.append((reward, collision))
            if self._file is not None:
                self._writer.writerow([self.steps, start // n, f"{reward:.6g}", ep["l"], int(collision)])
                self._file.flush()  # a row per line as it happens: `tail -f train_log.csv`, nothing lost at a kill
        return True

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def _on_training_end(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def stats(self) -> tuple[float | None, float | None]:
        """Mean reward and collision rate of the recent episodes (``None`` before the first)."""
        if not self.recent:
            return None, None
        rewards, collisions = zip(*self.recent)
        return float(np.mean(rewards)), float(np.mean(collisions))


class PeriodicEval(_PlatoonCallback):
    """Every ``eval_freq`` platoon steps: ``evaluate_fn(model)`` → a row of ``eval_log.csv``,
    TensorBoard scalars ``eval/*`` and ``best_model.zip`` when the mean reward improves.
    ``eval_at_start`` also evaluates before the first step (a warm-started policy); ``save_fn(model,
    path)`` writes ``best_model.zip`` (default: ``model.save``, atomically)."""

    def __init__(self, evaluate_fn: Callable[[Any], dict[str, Any]], eval_freq: int, log_path: Path | None = None,
                 best_model_path: Path | None = None, start_time: float | None = None,
                 eval_at_start: bool = False, save_fn: Callable[[Any, Path], None] | None = None) -> None:
        super().__init__()
        self.save_fn = save_fn or atomic_save_model
        self.evaluate_fn, self.eval_freq = evaluate_fn, eval_freq
        self.eval_at_start = eval_at_start
        self.log_path, self.best_model_path = log_path, best_model_path
        self.start_time = time.time() if start_time is None else start_time
        self.best = -math.inf
        self.last_metrics: dict[str, Any] | None = None
        self._last = 0

    def _on_training_start(self) -> None:
        self._last = self.steps
        if self.log_path is not None and self.log_path.exists():
            rows = read_csv(self.log_path)
            self.best = max((float(r["mean_reward"]) for r in rows), default=-math.inf)
            if rows:  # resumed: wall_time goes on from the last row
                self.start_time = time.time() - float(rows[-1]["wall_time"])
        if self.eval_at_start and self.steps == 0:
            self.run()

    def _on_step(self) -> bool:
        if self._crossed(self.eval_freq, self._last):
            self._last = self.steps
            self.run()
        return True

    def run(self) -> dict[str, Any]:
        metrics = self.evaluate_fn(self.model)
        self.last_metrics = metrics
        row = {"timesteps": self.steps, "wall_time": round(time.time() - self.start_time, 3)}
        row.update({k: metrics[k] for k in EVAL_FIELDS if k in metrics})
        for key in ("mean_reward", "collision_rate", "avg_headway", "avg_velocity", "speed_amplification",
                    "gap_error_last10"):
            if metrics.get(key) is not None:
                self.logger.record(f"eval/{key}", metrics[key])
        if self.log_path is not None:
            new = not self.log_path.exists()
            fields = EVAL_FIELDS if new else tuple(next(csv.reader(self.log_path.open()), EVAL_FIELDS))
            with open(self.log_path, "a", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
                if new:
                    writer.writeheader()
                writer.writerow(row)
        if metrics["mean_reward"] > self.best:
            self.best = metrics["mean_reward"]
            if self.best_model_path is not None:
                self.save_fn(self.model, self.best_model_path)
        return metrics


class DiagnosticsLog(_PlatoonCallback):
    """Every ``log_freq`` platoon steps: the learner's scalars to its SB3 logger (TensorBoard,
    step = platoon steps) and one row of ``diagnostics.csv``.

    The row holds what the learner last recorded — for MATD3 ``train/critic_loss``,
    ``train/actor_loss``, ``train/agent_{i}_q_mean``, ``train/actor_saturation_{d}`` (share of
    actor outputs with ``|tanh| > 0.99`` per action dimension), ``rollout/collision_rate`` and
    ``rollout/platoon_ep_rew_mean`` (the last 100 training episodes), ``rollout/filter_override_rate``
    (agent steps where the OVM branch ran, since the last row) — plus ``timesteps`` (platoon
    steps) and ``wall_time`` (s). Columns appear as the learner first records them (the file is
    rewritten with the wider header then, as SB3's CSV logger does).
    """

    def __init__(self, log_freq: int, path: Path | None = None) -> None:
        super().__init__()
        self.log_freq, self.path = log_freq, path
        self._last = 0
        self._start = time.time()
        self._columns: list[str] = []

    def _on_training_start(self) -> None:
        self._last = self.steps
        rows = read_csv(self.path) if self.path is not None else []
        if rows:
            self._columns = list(rows[0])
            self._start = time.time() - float(rows[-1].get("wall_time") or 0.0)

    def _on_step(self) -> bool:
        if self._crossed(self.log_freq, self._last):
            self._last = self.steps
            self.dump()
        return True

    def dump(self) -> None:
        """Record the rollout metrics, write the CSV row, then dump the logger (which clears it)."""
        record = getattr(self.model, "record_rollout_stats", None)
        if record is not None:
            record()
        values = {k: float(v) for k, v in self.model.logger.name_to_value.items()
                  if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)}
        if self.path is not None:
            self._write({"timesteps": self.steps, "wall_time": round(time.time() - self._start, 3), **values})
        self.model.dump_logs()

    def _write(self, row: dict[str, Any]) -> None:
        assert self.path is not None, "a DiagnosticsLog without a path writes no rows"
        path = self.path
        new = [k for k in row if k not in self._columns]
        if new or not path.exists():
            rows = read_csv(path)
            self._columns = self._columns + sorted(new, key=lambda k: (k not in ("timesteps", "wall_time"), k))
            from .utils import atomic_write_with

            def write(tmp: Path) -> None:
                with open(tmp, "w", newline="") as f:
                    writer = csv.DictWriter(f, fieldnames=self._columns)
                    writer.writeheader()
                    writer.writerows(rows)

            atomic_write_with(path, write)
        with open(path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self._columns).writerow({k: _fmt(v) for k, v in row.items()})


def _fmt(value: float) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


class Checkpointer(_PlatoonCallback):
    """Every ``checkpoint_freq`` platoon steps call ``save_fn()`` (model + replay buffer)."""

    def __init__(self, save_fn: Callable[[], None], checkpoint_freq: int) -> None:
        super().__init__()
        self.save_fn, self.checkpoint_freq = save_fn, checkpoint_freq
        self._last = 0

    def _on_training_start(self) -> None:
        self._last = self.steps

    def _on_step(self) -> bool:
        if self._crossed(self.checkpoint_freq, self._last):
            self._last = self.steps
            self.save_fn()
        return True


class FiniteGuard(BaseCallback):
    """Raise :class:`TrainingDivergedError` on a non-finite observation or reward (every step) or
    network parameter (every ``param_check_freq`` steps and before every save). A learner that
    checks its own observations and rewards (MATD3's ``check_finite``) is not checked twice."""

    def __init__(self, param_check_freq: int = 1000) -> None:
        super().__init__()
        self.param_check_freq = param_check_freq
        self._check_data = True

    def _init_callback(self) -> None:
        self._check_data = not getattr(self.model, "check_finite", False)

    def _on_step(self) -> bool:
        for key in ("new_obs", "rewards") if self._check_data else ():
            value = self.locals.get(key)
            if value is not None and not is_finite(value):  # the message only when it is needed
                raise TrainingDivergedError(f"non-finite {key.replace('new_', '')} at platoon step "
                                            f"{platoon_steps(self.model)}")
        if self.n_calls % self.param_check_freq == 0:
            check_parameters(self.model)
        return True


def check_parameters(model: Any) -> None:
    """Raise :class:`TrainingDivergedError` if any policy parameter is NaN or infinite."""
    import torch

    with torch.no_grad():
        for name, param in model.policy.named_parameters():
            if not is_finite(param):
                raise TrainingDivergedError(f"non-finite network parameter {name} at platoon step "
                                            f"{platoon_steps(model)} (the losses diverged; try a smaller "
                                            "learning rate)")


class ProgressBar(_PlatoonCallback):
    """A tqdm bar over platoon steps with the recent training reward and collision rate."""

    def __init__(self, total: int, episode_log: EpisodeLog, eval_cb: PeriodicEval | None = None,
                 file: Any = None) -> None:
        super().__init__()
        self.total, self.episode_log, self.eval_cb = total, episode_log, eval_cb
        self.file = file if file is not None else sys.stderr
        self.bar: Any = None  # a tqdm bar from the training start on
        self._shown = 0
        self._next_postfix = 0.0

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self._shown = self.steps
        self.bar = tqdm(total=self.total, initial=self._shown, unit="step", dynamic_ncols=True, file=self.file,
                        desc="platoon steps", smoothing=0.05)

    def _on_step(self) -> bool:
        steps = min(self.steps, self.total)
        self.bar.update(steps - self._shown)
        self._shown = steps
        now = time.monotonic()
        if now >= self._next_postfix:
            self._next_postfix = now + 0.5
            reward, collisions = self.episode_log.stats()
            postfix: dict[str, str] = {}
            if reward is not None and collisions is not None:
                postfix["reward"] = f"{reward:.2f}"
                postfix["collisions"] = f"{100 * collisions:.0f}%"
            if self.eval_cb is not None and self.eval_cb.last_metrics is not None:
                postfix["eval"] = f"{self.eval_cb.last_metrics['mean_reward']:.2f}"
            self.bar.set_postfix(postfix, refresh=False)
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """Rows of a CSV log as dicts (empty if the file is missing)."""
    path = Path(path)
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def truncate_csv(path: Path, max_timesteps: int) -> None:
    """Drop the rows logged after ``max_timesteps`` (resuming from an earlier checkpoint)."""
    rows = read_csv(path)
    if not rows:
        return
    keep = [r for r in rows if int(float(r["timesteps"])) <= max_timesteps]
    if len(keep) != len(rows):
        from .utils import atomic_write_with

        def write(tmp: Path) -> None:
            with open(tmp, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(rows[0]))
                writer.writeheader()
                writer.writerows(keep)

        atomic_write_with(path, write)
