"""Share a grid of independent jobs among workers through an Optuna study: ``scripts/reproduce_paper.py
--worker`` trains the cells of its grid (learner × scenario × N × seed) this way.

**Why an Optuna storage.** The package already ships and tests one for ``sb3_cacc tune``
(:mod:`.storage`): a journal file that needs no server and is safe for several processes of one
machine, PostgreSQL (any SQLAlchemy URL) for many machines, a lock around "look, then claim",
and a dead worker's trial failed and queued again (RDB heartbeats; on the journal, the worker's
host and pid). Optuna's trial states are the queue a grid needs: a ``WAITING`` trial is claimed
by exactly one worker (``study.ask`` moves it to ``RUNNING`` atomically), ``COMPLETE`` is done,
``FAIL`` is retried. No new service (Redis, a job server), no new dependency, and
``optuna-dashboard`` shows the grid's progress.

One study per grid, one trial per claim:

- Opening the study (:func:`open_grid_study`), a worker queues one ``WAITING`` trial per cell
  that is not done, not queued and not running (``user_attrs["cell"]``, the cell's fields beside
  it, and ``params["cell"]`` once claimed). The first worker queues them all; a later one queues
  again the cells whose trials failed with an error or ran out of retries. A cell with a
  ``COMPLETE`` trial, or that ``is_done`` says is done (its run folder holds a finished run),
  is never queued: a finished cell is never redone.
- A worker (:func:`run_grid_worker`), holding the study's lock, fails the trials of dead
  workers (which queues each again, up to the storage's ``max_retry``), claims the first
  ``WAITING`` trial, writes its host and pid into it and lets the lock go; then it runs the cell
  (a cell found done by then is completed without running). The trial ends ``COMPLETE`` (its
  value: the seconds the cell ran) or ``FAIL`` (an error: logged, and the worker goes on with
  the next cell). Ctrl-C or SIGTERM queues the worker's cell again before the worker stops.
- With nothing ``WAITING``, a worker waits while others run cells (one of them may die and its
  cell come back), and returns once nothing is ``WAITING`` or ``RUNNING``.

The cell itself must be resumable: a worker that claims a killed worker's cell continues its run
folder (:func:`sb3_cacc.run_folder.continuation`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import re
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping

import optuna
from optuna.exceptions import ExperimentalWarning
from optuna.trial import FrozenTrial, TrialState

from .storage import WORKER_ATTR, StorageHandle, worker_identity

CELL_ATTR = "cell"
"""User attribute (and parameter) of every trial: the key of the cell it runs."""
GRID_ATTR = "grid"
"""User attribute of the study: ``{"cells": [keys], "fingerprint": ...}`` of the grid it runs."""
Cells = Mapping[str, Mapping[str, Any]]
"""The grid: each cell's key (e.g. its run folder's name) to its fields (JSON values, kept as user attributes)."""


class _NoInterruptTraceback(logging.Filter):
    """Drops Optuna's two records of a trial failed by a Ctrl-C or SIGTERM: "Trial N failed with
    parameters ... because of the following error" (with its traceback) and the "Trial N failed with
    value None." after it. The worker says "interrupted; queued again" instead. Keyed on the trial
    number, so that one filter on several handlers drops both records on each."""

    _TRIAL = re.compile(r"Trial (\d+) failed with ")

    def __init__(self) -> None:
        super().__init__()
        self.interrupted: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        match = self._TRIAL.match(message)
        if record.exc_info and isinstance(record.exc_info[1], KeyboardInterrupt):
            if match:
                self.interrupted.add(match.group(1))
            return False
        return not (match and match.group(1) in self.interrupted and "failed with value" in message)


@contextlib.contextmanager
def _quiet_interrupts() -> Iterator[None]:
    """:class:`_NoInterruptTraceback` on the handlers of Optuna's logger, for a block."""
    handlers, quiet = logging.getLogger("optuna").handlers, _NoInterruptTraceback()
    for handler in handlers:
        handler.addFilter(quiet)
    try:
        yield
    finally:
        for handler in handlers:
            handler.removeFilter(quiet)


class GridError(RuntimeError):
    """A study that holds another grid, or a trial that names no cell of this one."""


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def grid_study_name(prefix: str, definition: Any) -> str:
    """``{prefix}-{12 hex digits}``: the same name for the same grid (cells and their configs), another for another."""
    text = json.dumps(definition, sort_keys=True, default=str)
    return f"{prefix}-{hashlib.sha1(text.encode()).hexdigest()[:12]}"


def _trials_of(study: optuna.Study) -> dict[str, list[FrozenTrial]]:
    out: dict[str, list[FrozenTrial]] = {}
    for t in study.get_trials(deepcopy=False):
        out.setdefault(str(t.user_attrs.get(CELL_ATTR)), []).append(t)
    return out


def queue_missing(study: optuna.Study, cells: Cells, is_done: Callable[[str], bool],
                  keys: list[str] | None = None) -> list[str]:
    """Queue a ``WAITING`` trial for each cell of ``keys`` (default: all) that has no ``COMPLETE``,
    ``WAITING`` or ``RUNNING`` trial and is not done; their keys. Call it holding the study's lock."""
    trials = _trials_of(study)
    queued = []
    for key in keys if keys is not None else list(cells):
        states = {t.state for t in trials.get(key, [])}
        if states & {TrialState.COMPLETE, TrialState.WAITING, TrialState.RUNNING} or is_done(key):
            continue
        study.enqueue_trial({CELL_ATTR: key}, user_attrs={CELL_ATTR: key, **cells[key]})
        queued.append(key)
    return queued


def open_grid_study(handle: StorageHandle, name: str, cells: Cells, is_done: Callable[[str], bool],
                    fingerprint: str = "") -> optuna.Study:
    """Create the grid's study or join it (checking it holds the same grid), and queue the cells not yet
    done, under the study's lock (two workers starting together queue each cell once).

    :raises GridError: the study ``name`` holds another grid.
    """
    lock = handle.ask_lock(name)
    lock.acquire()
    try:
        study = optuna.create_study(study_name=name, storage=handle.storage, load_if_exists=True,
                                    direction="minimize", sampler=optuna.samplers.RandomSampler(seed=0))
        mine = {"cells": list(cells), "fingerprint": fingerprint}
        theirs = study.user_attrs.get(GRID_ATTR)
        if theirs is None:
            study.set_user_attr(GRID_ATTR, mine)
        elif theirs != mine:
            raise GridError(f"study {name!r} in {handle.masked} holds another grid ({len(theirs.get('cells', []))} "
                            f"cells); use the same flags, or another study name")
        handle.fail_stale_trials(study)  # a dead worker's cell is queued again by the retry, not twice
        queue_missing(study, cells, is_done)
    finally:
        lock.release()
    return study


def grid_state(study: optuna.Study, cells: Cells, is_done: Callable[[str], bool]) -> tuple[list[str], list[str]]:
    """``(done, not done)`` cell keys: done = a ``COMPLETE`` trial, or ``is_done``."""
    trials = _trials_of(study)
    done = [k for k in cells if any(t.state == TrialState.COMPLETE for t in trials.get(k, [])) or is_done(k)]
    return done, [k for k in cells if k not in done]


@dataclass
class GridReport:
    """What one worker did, and where the grid stands when it returns."""

    study_name: str
    ran: list[str] = field(default_factory=list)
    """Cells this worker ran to the end."""
    found_done: list[str] = field(default_factory=list)
    """Cells this worker claimed and found done (completed without running)."""
    errors: list[str] = field(default_factory=list)
    """Cells whose run raised an error in this worker (their trials are ``FAIL``)."""
    done: list[str] = field(default_factory=list)
    """Cells of the grid done when the worker returned."""
    pending: list[str] = field(default_factory=list)
    """Cells of the grid not done when the worker returned (failed; a new worker queues them again)."""

    @property
    def finished(self) -> bool:
        """Every cell of the grid is done."""
        return not self.pending


class _Claim:
    """The objective of one claim: tags the trial with this worker, lets the lock go, runs the cell."""

    def __init__(self, cells: Cells, run_cell: Callable[[str], float | None], is_done: Callable[[str], bool],
                 lock: Any, log: Callable[[str], None]) -> None:
        self.cells, self.run_cell, self.is_done, self.lock, self.log = cells, run_cell, is_done, lock, log
        self.key: str | None = None
        self.outcome = ""

    def __call__(self, trial: optuna.Trial) -> float:
        trial.set_user_attr(WORKER_ATTR, worker_identity())  # before the lock goes: the journal's liveness check
        self.lock.release()
        key = trial.user_attrs.get(CELL_ATTR)
        if not isinstance(key, str) or key not in self.cells:
            raise GridError(f"trial {trial.number} names no cell of this grid ({key!r})")
        self.key, self.outcome = key, "error"
        trial.suggest_categorical(CELL_ATTR, list(self.cells))  # the queued value
        if self.is_done(key):
            self.log(f"cell {key}: already done (trial {trial.number})")
            trial.set_user_attr("found_done", True)
            self.outcome = "found_done"
            return 0.0
        self.log(f"cell {key}: running (trial {trial.number})")
        start = time.monotonic()
        self.run_cell(key)
        seconds = time.monotonic() - start
        self.log(f"cell {key}: done in {seconds:.0f} s (trial {trial.number})")
        self.outcome = "ran"
        return seconds


def run_grid_worker(handle: StorageHandle, name: str, cells: Cells, run_cell: Callable[[str], float | None],
                    is_done: Callable[[str], bool], fingerprint: str = "", poll_interval: float = 10.0,
                    log: Callable[[str], None] = _log) -> GridReport:
    """Claim and run cells of the grid's study until none is waiting or running (module docstring).

    :param handle: the storage (:func:`sb3_cacc.tuning.storage.open_storage`); its heartbeat interval,
        grace period and ``max_retry`` decide when a dead worker's cell comes back, and how often.
    :param name: the study's name (one per grid: :func:`grid_study_name`).
    :param cells: the grid, in the order its cells are claimed.
    :param run_cell: runs one cell by its key (resuming whatever a killed worker left); raises on failure.
    :param is_done: whether a cell is done without a trial saying so (its run folder holds a finished run).
    :param fingerprint: what defines the grid beyond its keys (checked against the study's).
    :param poll_interval: seconds between looks while other workers' cells run.
    :raises GridError: the study holds another grid.
    :raises KeyboardInterrupt: Ctrl-C or SIGTERM (from the cell's training), after its cell is queued again.
    """
    study = open_grid_study(handle, name, cells, is_done, fingerprint)
    lock = handle.ask_lock(name)
    claim = _Claim(cells, run_cell, is_done, lock, log)
    report, waiting_said = GridReport(name), False
    while True:
        lock.acquire()
        try:
            failed = handle.fail_stale_trials(study)
            if failed:
                log(f"trial(s) {failed}: their worker is gone; marked FAIL and queued again")
            if not study.get_trials(deepcopy=False, states=(TrialState.WAITING,)):
                running = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
                if not running:
                    break
                if not waiting_said:
                    log(f"no cell left to claim; waiting for {len(running)} running elsewhere "
                        f"({', '.join(str(t.user_attrs.get(CELL_ATTR)) for t in running)})")
                    waiting_said = True
                lock.release()
                time.sleep(poll_interval)
                continue
            waiting_said = False
            claim.key, claim.outcome = None, ""
            try:
                with warnings.catch_warnings(), _quiet_interrupts():
                    warnings.simplefilter("ignore", ExperimentalWarning)
                    study.optimize(claim, n_trials=1, catch=(Exception,), gc_after_trial=True)
            except KeyboardInterrupt:
                if claim.key is not None:  # its run folder holds a checkpoint: another worker resumes it
                    lock.acquire()
                    queue_missing(study, cells, lambda k: False, [claim.key])
                    log(f"cell {claim.key}: interrupted; queued again")
                raise
            if claim.outcome == "ran":
                report.ran.append(str(claim.key))
            elif claim.outcome == "found_done":
                report.found_done.append(str(claim.key))
            elif claim.key is not None:
                report.errors.append(claim.key)
                log(f"cell {claim.key}: failed (the error is above); a new worker queues it again")
        finally:
            lock.release()
    report.done, report.pending = grid_state(study, cells, is_done)
    return report


__all__ = ["run_grid_worker", "open_grid_study", "queue_missing", "grid_state", "grid_study_name", "GridReport",
           "GridError", "CELL_ATTR", "GRID_ATTR", "Cells"]
