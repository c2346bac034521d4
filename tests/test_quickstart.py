"""The quick start of the README (and docs/cli.md), run command by command exactly as written.

The code block that follows the ``<!-- quickstart`` marker is parsed from each document, so the
documented commands and the tested ones cannot drift apart.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO as ROOT

DOC = ROOT / "docs" / "cli.md"
README = ROOT / "README.md"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def quickstart_commands(doc: Path = DOC) -> list[str]:
    text = doc.read_text()
    match = re.search(r"<!-- quickstart.*?-->\s*```bash\n(.*?)```", text, flags=re.S)
    assert match, f"{doc.name} has no quickstart code block"
    return [line.strip() for line in match.group(1).splitlines() if line.strip() and not line.startswith("#")]


def test_quickstart_block_is_parsed() -> None:
    commands = quickstart_commands()
    assert commands[0].startswith("sb3_cacc train ") and all(c.startswith("sb3_cacc ") for c in commands)
    assert quickstart_commands(README) == commands, "the README's quick start differs from docs/cli.md's"


@pytest.mark.slow
def test_quickstart_runs_as_documented(tmp_path: Path) -> None:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    for command in quickstart_commands():
        argv = [sys.executable, "-m", "sb3_cacc.cli", *shlex.split(command)[1:]]
        proc = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"{command}\n{proc.stderr[-2000:]}"
        if "evaluate" in command or "compare" in command:
            assert "avg headway" in proc.stdout
    run = tmp_path / "runs" / "quickstart"
    for name in ("model.zip", "config.yml", "final_eval.json", "checkpoints/latest.json", "compare.csv"):
        assert (run / name).is_file(), name
    for png in ("episode.png", "curves.png", "compare.png"):
        assert (run / png).read_bytes()[:8] == PNG_MAGIC
    metrics = json.loads((run / "eval.json").read_text())
    assert metrics["episodes"] == 20 and {"collisions", "avg_headway", "avg_velocity", "mean_reward"} <= set(metrics)
