"""Where studies live: an embedded journal file by default, an RDB server (PostgreSQL) for many workers.

- **Default: Optuna's** ``JournalStorage`` **on a** ``JournalFileBackend``: one append-only file
  (``<out>/study.journal``), no server, no schema migrations, safe for several local processes
  (the backend takes a lock file for every append, and readers replay the log). SQLite would also
  need no server, but it serialises writers with a database-wide lock that Optuna's own docs warn
  about under parallel workers ("database is locked"), and it gives nothing the journal does not.
  ``optuna-dashboard study.journal`` reads the file directly.
- **Many workers or machines:** ``--storage postgresql://user@host/db`` (any SQLAlchemy URL works:
  ``sqlite:///file.db`` and ``mysql://`` too) through ``RDBStorage`` with heartbeats, so a trial
  whose worker died is marked ``FAIL`` by the next worker and retried once
  (``RetryHeartbeatStaleTrialCallback(max_retry=1)``).

The journal has no heartbeats, so for it each trial records its worker's host and process
(``user_attrs["worker"]``); a running trial of this host whose process is gone is failed and
retried the same way. A lock around "count the trials, then ask for one" (a file lock locally,
a PostgreSQL advisory lock on a server) keeps concurrent workers from overshooting the budget.

Passwords never leave this module in clear: :func:`mask_url` is what is printed or stored, and
:func:`redact` scrubs any text (error messages, log records) of the password.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import socket
import time
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence
from urllib.parse import quote, quote_plus, unquote

import optuna
from optuna.exceptions import ExperimentalWarning
from optuna.storages import BaseStorage
from optuna.storages.journal import JournalFileBackend
from optuna.trial import FrozenTrial, TrialState

from ..utils import process_exists

WORKER_ATTR = "worker"
"""User attribute of every trial: ``{"host": ..., "pid": ..., "start": ...}`` of the worker running it."""


class StorageError(RuntimeError):
    """A storage that cannot be opened or reached; the message is one line, with no password."""


# -- masking ------------------------------------------------------------------------------------
def _password(url: str) -> str | None:
    if "://" not in url:
        return None
    try:
        from sqlalchemy.engine import make_url

        return make_url(url).password
    except Exception:  # not an SQLAlchemy URL: fall back to the generic user:password@ form
        netloc = url.split("://", 1)[1].split("/", 1)[0]
        if "@" in netloc and ":" in netloc.rsplit("@", 1)[0]:
            return unquote(netloc.rsplit("@", 1)[0].split(":", 1)[1])
        return None


def mask_url(url: str | None) -> str | None:
    """``postgresql://user:***@host/db`` for ``postgresql://user:secret@host/db``; files unchanged."""
    if url is None:
        return None
    return redact(url, secrets_of(url))


def secrets_of(url: str | None) -> list[str]:
    """The strings that must never be shown for ``url``: its password, raw and URL-encoded."""
    secret = _password(url) if url else None
    if not secret:
        return []
    return sorted({secret, quote(secret, safe=""), quote_plus(secret)}, key=len, reverse=True)


def redact(text: str, secrets: Sequence[str | None]) -> str:
    """``text`` with every secret replaced by ``***``."""
    for s in sorted((s for s in secrets if s), key=len, reverse=True):
        text = text.replace(s, "***")
    return text


class RedactingFilter(logging.Filter):
    """A logging filter that scrubs secrets from every record passing through a handler."""

    def __init__(self, secrets: list[str]) -> None:
        super().__init__()
        self.secrets = secrets

    def filter(self, record: logging.LogRecord) -> bool:
        if self.secrets:
            message = record.getMessage()
            clean = redact(message, self.secrets)
            if clean != message:
                record.msg, record.args = clean, None
            if record.exc_info and record.exc_info[1] is not None:
                import traceback

                record.exc_text = redact("".join(traceback.format_exception(*record.exc_info)), self.secrets)
                record.exc_info = None
        return True


@contextlib.contextmanager
def redacted_logging(secrets: list[str]) -> Iterator[None]:
    """Install a :class:`RedactingFilter` on the handlers of Optuna's, our own and the root logger."""
    handlers = {h for name in ("optuna", "sb3_cacc.tuning", None) for h in logging.getLogger(name).handlers}
    filt = RedactingFilter(secrets)
    for h in handlers:
        h.addFilter(filt)
    try:
        yield
    finally:
        for h in handlers:
            h.removeFilter(filt)


# -- the worker's identity (dead-worker detection without heartbeats) ----------------------------
def _process_start(pid: int) -> str | None:
    """Start time of a process in clock ticks since boot (Linux), to tell a reused pid apart."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def worker_identity() -> dict[str, Any]:
    pid = os.getpid()
    return {"host": socket.gethostname(), "pid": pid, "start": _process_start(pid)}


def _worker_alive(worker: dict[str, Any]) -> bool:
    pid = int(worker.get("pid", -1))
    if pid <= 0:
        return True
    if not process_exists(pid):
        return False
    start = worker.get("start")
    return start is None or _process_start(pid) in (None, start)


# -- the ask lock --------------------------------------------------------------------------------
class _FileLock:
    """An exclusive ``flock`` on a side file; released by the kernel if the process dies."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = None

    def acquire(self) -> None:
        if self._fd is None:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
            fcntl.flock(fd, fcntl.LOCK_EX)
            self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


class _AdvisoryLock:
    """A PostgreSQL session advisory lock on its own connection; the server drops it with the session."""

    def __init__(self, url: str, key: str) -> None:
        self.url, self.key = url, zlib.crc32(key.encode()) & 0x7FFFFFFF
        self._engine: Any = None
        self._conn: Any = None

    def acquire(self) -> None:
        import sqlalchemy

        if self._engine is None:
            self._engine = sqlalchemy.create_engine(self.url, poolclass=sqlalchemy.pool.NullPool,
                                                    connect_args={"connect_timeout": 10})
        if self._conn is None:
            self._conn = self._engine.connect()
            self._conn.execute(sqlalchemy.text("SELECT pg_advisory_lock(:k)"), {"k": self.key})

    def release(self) -> None:
        import sqlalchemy

        if self._conn is not None:
            try:
                self._conn.execute(sqlalchemy.text("SELECT pg_advisory_unlock(:k)"), {"k": self.key})
            finally:
                self._conn.close()
                self._conn = None


class _NoLock:
    def acquire(self) -> None:
        pass

    def release(self) -> None:
        pass


# -- opening a storage ---------------------------------------------------------------------------
@dataclass
class StorageHandle:
    """An opened study storage and what the worker loop needs around it."""

    storage: BaseStorage
    url: str
    """The URL or path as given (may hold a password: never print it, use :attr:`masked`)."""
    kind: str
    """``"journal"`` or ``"rdb"``."""
    heartbeat: bool = False
    retry: Callable[[optuna.Study, FrozenTrial], None] | None = None
    secrets: list[str] = field(default_factory=list)
    _lock_factory: Callable[[str], Any] = field(default=lambda key: _NoLock(), repr=False)

    @property
    def masked(self) -> str:
        return mask_url(self.url) or ""

    def ask_lock(self, study_name: str) -> Any:
        """A lock (``acquire``/``release``) held from counting the trials until a new one exists."""
        return self._lock_factory(study_name)

    def fail_stale_trials(self, study: optuna.Study) -> list[int]:
        """Fail the running trials whose worker is gone, retry them once; their numbers."""
        if self.heartbeat:
            before = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,))}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ExperimentalWarning)
                optuna.storages.fail_stale_trials(study)
            after = study.get_trials(deepcopy=False, states=(TrialState.FAIL,))
            return sorted(t.number for t in after if t.number not in before)
        if self.kind != "journal":
            return []
        host, failed = socket.gethostname(), []
        for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            worker = t.user_attrs.get(WORKER_ATTR)
            if not isinstance(worker, dict) or worker.get("host") != host or _worker_alive(worker):
                continue
            try:
                if not self.storage.set_trial_state_values(t._trial_id, state=TrialState.FAIL):
                    continue
            except optuna.exceptions.UpdateFinishedTrialError:
                continue  # another worker got there first
            failed.append(t.number)
            if self.retry is not None:
                self.retry(study, self.storage.get_trial(t._trial_id))
        return failed


def _retry_callback(max_retry: int) -> Callable[[optuna.Study, FrozenTrial], None] | None:
    if max_retry <= 0:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExperimentalWarning)
        return optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=max_retry)


def _first_line(e: BaseException) -> str:
    orig = getattr(e, "orig", None)  # SQLAlchemy wraps the driver's error
    text = str(orig if orig is not None else e).strip()
    return (text.splitlines() or [type(e).__name__])[0].strip()


def driver_url(url: str) -> str:
    """``url`` with an explicit PostgreSQL driver when only psycopg2 is installed.

    SQLAlchemy 2.1 maps a bare ``postgresql://`` to psycopg 3; the ``postgres`` extra installs
    psycopg2, so a bare URL is pointed at it unless psycopg 3 is there.
    """
    import importlib.util

    scheme, sep, rest = url.partition("://")
    if scheme.lower() in ("postgresql", "postgres") and importlib.util.find_spec("psycopg") is None \
            and importlib.util.find_spec("psycopg2") is not None:
        return f"postgresql+psycopg2{sep}{rest}"
    return url


def _schema_race(e: BaseException) -> bool:
    """Several workers creating a fresh database's tables at once: all but one hit a duplicate."""
    text = str(e).lower()
    return "duplicate key" in text or "already exists" in text or "unique constraint" in text


def _rdb_storage(engine_url: str, engine_kwargs: dict[str, Any], heartbeat_interval: int, grace_period: int,
                 retry: Any, attempts: int = 5) -> optuna.storages.RDBStorage:
    """``RDBStorage`` with heartbeats; retried when a concurrent worker is creating the schema."""
    for attempt in range(attempts):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ExperimentalWarning)
                return optuna.storages.RDBStorage(
                    engine_url, engine_kwargs=engine_kwargs, heartbeat_interval=heartbeat_interval,
                    grace_period=grace_period, heartbeat_stale_trial_callback=retry)
        except Exception as e:
            if attempt == attempts - 1 or not _schema_race(e):
                raise
            time.sleep(0.5 * (attempt + 1))  # the other worker finishes the schema meanwhile
    raise AssertionError("unreachable")


def open_storage(url: str, heartbeat_interval: int = 60, grace_period: int = 180,
                 max_retry: int = 1) -> StorageHandle:
    """Open ``url``: a journal file path (``PATH`` or ``journal:PATH``) or an SQLAlchemy URL.

    Raises :class:`StorageError` with a one-line, password-free message when the storage cannot
    be opened or the server cannot be reached.
    """
    secrets = secrets_of(url)
    retry = _retry_callback(max_retry)
    if "://" not in url:
        path = Path(url[len("journal:"):] if url.startswith("journal:") else url).expanduser()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            backend = JournalFileBackend(str(path))
        except OSError as e:
            raise StorageError(f"cannot open the study journal {path}: {e.strerror or e}") from None
        return StorageHandle(optuna.storages.JournalStorage(backend), url, "journal", retry=retry,
                             secrets=secrets, _lock_factory=lambda key: _FileLock(Path(f"{path}.ask.lock")))
    scheme = url.split("://", 1)[0].lower()
    if scheme.startswith(("redis", "grpc")):
        raise StorageError(f"storage {mask_url(url)}: unsupported scheme {scheme!r}; use a journal file or an "
                           "SQLAlchemy URL (postgresql://, sqlite:///, mysql://)")
    engine_url = driver_url(url)
    engine_kwargs: dict[str, Any] = {"pool_pre_ping": True}
    if scheme.startswith("postgres"):
        engine_kwargs["connect_args"] = {"connect_timeout": 10}
    try:
        storage = _rdb_storage(engine_url, engine_kwargs, heartbeat_interval, grace_period, retry)
    except ImportError as e:
        raise StorageError(f"storage {mask_url(url)} needs a database driver: {redact(_first_line(e), secrets)} "
                           "(for PostgreSQL: pip install 'sb3_cacc[postgres]')") from None
    except Exception as e:  # SQLAlchemy's OperationalError, ArgumentError, ...
        raise StorageError(f"cannot reach the study database {mask_url(url)}: "
                           f"{redact(_first_line(e), secrets)}") from None
    if scheme.startswith("postgres"):
        lock_factory: Callable[[str], Any] = lambda key: _AdvisoryLock(engine_url, f"sb3_cacc.tune:{key}")
    elif scheme.startswith("sqlite") and ":///" in url and ":memory:" not in url:
        db = url.split(":///", 1)[1].split("?", 1)[0]
        lock_factory = lambda key: _FileLock(Path(f"{db}.ask.lock"))
    else:
        lock_factory = lambda key: _NoLock()
    return StorageHandle(storage, url, "rdb", heartbeat=True, retry=retry, secrets=secrets,
                         _lock_factory=lock_factory)
