"""Optuna tuning of reward weights, filter gain ranges and learner hyperparameters (``sb3_cacc tune``).

- :mod:`.space`: search-space files (dotted train-config keys and their distributions);
- :mod:`.objective`: train a trial, score it on the preset's fixed evaluation, prune;
- :mod:`.storage`: the default journal file, RDB servers with heartbeats, password masking;
- :mod:`.runner`: a worker that shares a study's global budget with any number of others;
- :mod:`.grid`: workers that share a grid of jobs (``scripts/reproduce_paper.py --worker``'s cells) through a study;
- :mod:`.report`: trials table, best trial, importances, Optuna's plots;
- :mod:`.command`: the ``tune`` subcommand.

The repository's ``tuning/`` folder holds the shipped search spaces, the worker launcher and the
step-by-step set-up of a distributed study (``tuning/README.md``).
"""

from .command import add_tune_parser, run_tune
from .objective import Objective, ObjectiveSettings, TrialEvalCallback, eval_env_kwargs, scored_metrics
from .report import report
from .runner import TuneError, TuneResult, TuneSettings, best_trials, tune, write_best_config
from .space import Param, SearchSpace, SearchSpaceError, load_search_space, parse_search_space
from .storage import StorageError, StorageHandle, mask_url, open_storage, redact

__all__ = [
    "tune", "TuneSettings", "TuneResult", "TuneError", "report", "best_trials", "write_best_config",
    "Objective", "ObjectiveSettings", "TrialEvalCallback", "eval_env_kwargs", "scored_metrics",
    "SearchSpace", "Param", "SearchSpaceError", "load_search_space", "parse_search_space",
    "StorageHandle", "StorageError", "open_storage", "mask_url", "redact", "add_tune_parser", "run_tune",
]
