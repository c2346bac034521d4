"""The benchmark scripts (long runs, not tests) at least start: their command lines parse."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


@pytest.mark.parametrize("name", ["bench_env", "bench_train", "bench_compile", "bench_adam_step", "bench_learning",
                                  "bench_nc"])
def test_bench_script_help(name):
    done = subprocess.run([sys.executable, str(SCRIPTS / f"{name}.py"), "--help"], cwd=SCRIPTS,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "usage:" in done.stdout
