"""A throw-away PostgreSQL server for the distributed-tuning tests.

It runs ``initdb`` and ``pg_ctl`` from ``PATH`` or Debian's ``/usr/lib/postgresql/*/bin``
(``apt-get install postgresql`` puts them there; ``.ci/run`` does that). PostgreSQL refuses to
run as root, so as root the server runs as the ``postgres`` system user (created if missing)
through ``runuser``. The data folder is a fresh temporary folder, the server listens on
127.0.0.1 only, on a free port, with no Unix socket outside that folder, and the one role has a
random password (scram-sha-256 for every connection), so a test can check it never leaks.
"""

from __future__ import annotations

import glob
import os
import pwd
import secrets
import shutil
import socket
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path


class PostgresUnavailable(RuntimeError):
    """No PostgreSQL binaries on this machine."""


def find_bindir() -> Path:
    """The folder holding ``initdb`` and ``pg_ctl`` (newest Debian version first, then ``PATH``)."""
    candidates = sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(p.split("/")[-2])
                        if p.split("/")[-2].isdigit() else 0, reverse=True)
    initdb = shutil.which("initdb")
    if initdb:
        candidates.append(str(Path(os.path.realpath(initdb)).parent))
    for folder in candidates:
        if all(Path(folder, tool).is_file() for tool in ("initdb", "pg_ctl", "postgres")):
            return Path(folder)
    raise PostgresUnavailable("no PostgreSQL binaries (initdb, pg_ctl) in PATH or /usr/lib/postgresql/*/bin; "
                              "install them: apt-get install -y postgresql")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class PostgresServer:
    root: Path
    bindir: Path
    port: int
    user: str
    password: str
    database: str = "optuna"
    run_as: str | None = None

    @property
    def url(self) -> str:
        return f"postgresql://{self.user}:{self.password}@127.0.0.1:{self.port}/{self.database}"

    @property
    def data(self) -> Path:
        return self.root / "data"

    def _run(self, *cmd: str) -> subprocess.CompletedProcess:
        prefix = ["runuser", "-u", self.run_as, "--"] if self.run_as else []
        result = subprocess.run(prefix + list(cmd), capture_output=True, text=True, timeout=120)
        if result.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd[:2])} failed ({result.returncode}): {result.stderr.strip()[-2000:]}")
        return result

    def start(self) -> None:
        pwfile = self.root / "pwfile"
        pwfile.write_text(self.password + "\n")
        if self.run_as:
            entry = pwd.getpwnam(self.run_as)
            for path in (self.root, pwfile):
                os.chown(path, entry.pw_uid, entry.pw_gid)
        self._run(str(self.bindir / "initdb"), "-D", str(self.data), "-U", self.user, f"--pwfile={pwfile}",
                  "--auth=scram-sha-256", "--encoding=UTF8", "--no-instructions")
        pwfile.unlink()
        options = f"-p {self.port} -c listen_addresses=127.0.0.1 -k {self.data} -c max_connections=50 -c fsync=off"
        self._run(str(self.bindir / "pg_ctl"), "-D", str(self.data), "-o", options, "-l", str(self.root / "server.log"),
                  "-w", "-t", "60", "start")
        import psycopg2

        conn = psycopg2.connect(host="127.0.0.1", port=self.port, user=self.user, password=self.password,
                                dbname="postgres", connect_timeout=10)
        conn.autocommit = True
        with conn.cursor() as cur:
            cur.execute(f"CREATE DATABASE {self.database}")
        conn.close()

    def stop(self) -> None:
        try:
            self._run(str(self.bindir / "pg_ctl"), "-D", str(self.data), "-m", "immediate", "-w", "stop")
        finally:
            shutil.rmtree(self.root, ignore_errors=True)


def _unprivileged_user() -> str | None:
    """``None`` when not root; else the ``postgres`` user, created if this machine lacks it."""
    if os.geteuid() != 0:
        return None
    try:
        pwd.getpwnam("postgres")
    except KeyError:
        subprocess.run(["useradd", "--system", "--no-create-home", "--shell", "/usr/sbin/nologin", "postgres"],
                       check=True, capture_output=True)
    return "postgres"


def start_server() -> PostgresServer:
    """Start a fresh server (raises :class:`PostgresUnavailable` without binaries)."""
    bindir = find_bindir()
    root = Path(tempfile.mkdtemp(prefix="sb3cacc-pg-", dir="/tmp"))
    os.chmod(root, 0o700)
    server = PostgresServer(root, bindir, _free_port(), "tuner", "pw-" + secrets.token_hex(12),
                            run_as=_unprivileged_user())
    try:
        server.start()
    except BaseException:
        try:
            server.stop()
        except Exception:
            shutil.rmtree(root, ignore_errors=True)
        raise
    return server
