"""The benchmark scripts (long runs, not tests) at least start: their command lines parse."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


@pytest.mark.parametrize("name", ["bench_env", "bench_train", "bench_compile", "bench_adam_step", "bench_learning",
                                  "bench_nc", "profile_update"])
def test_bench_script_help(name):
    done = subprocess.run([sys.executable, str(SCRIPTS / f"{name}.py"), "--help"], cwd=SCRIPTS,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "usage:" in done.stdout


def test_profile_update_counts_matmul_flops(monkeypatch):
    # profile_update.py imports bench_train as a sibling module: scripts/ on the path, as when it runs
    monkeypatch.syspath_prepend(str(SCRIPTS))
    import profile_update

    assert profile_update.matmul_flops("aten::addmm", [[128], [32, 288], [288, 128], [], []]) == 2 * 32 * 288 * 128
    assert profile_update.matmul_flops("aten::mm", [[64, 768], [768, 11]]) == 2 * 64 * 768 * 11
    assert profile_update.matmul_flops("aten::bmm", [[2, 128, 64], [2, 64, 64]]) == 2 * 2 * 128 * 64 * 64
    assert profile_update.matmul_flops("aten::mm", [[], []]) == 0  # shapes the profiler did not record
