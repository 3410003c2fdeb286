"""PyBullet's banner is silenced (envs/quiet.py, envs/sim.py), and nothing else is."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(code: str, *args: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-c", code] if code else [sys.executable, *args]
    return subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_making_an_env_prints_nothing():
    result = _run("import envs, gymnasium as gym; e = gym.make('CalvinReplica-D-v0', obs_mode='state'); "
                  "e.reset(seed=0); e.close()")
    assert result.returncode == 0, result.stderr
    assert result.stdout == ""  # no "argv[0]=" from the client's connect
    assert "pybullet build time" not in result.stderr  # the import's banner (PyBullet prints it on stderr)


def test_recorder_help_has_no_banner():
    result = _run("", "-m", "envs.demos", "--help")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: python -m envs.demos") and "pybullet" not in result.stderr


def test_what_the_block_does_not_silence_still_shows():
    # Silencing stdout: C-level and os-level writes to fd 1 vanish, stderr shows, and the exception propagates
    # (its traceback on stderr, after fd 1 is restored).
    code = """
import ctypes, os, sys
from envs.quiet import c_output_silenced
print("before", flush=True)
try:
    with c_output_silenced(stdout=True):
        ctypes.CDLL(None).printf(b"hidden printf\\n")
        os.write(1, b"hidden write\\n")
        os.write(2, b"shown on stderr\\n")
        raise RuntimeError("boom")
finally:
    print("after", flush=True)
"""
    result = _run(code)
    assert result.returncode == 1
    assert result.stdout == "before\nafter\n"
    assert "shown on stderr" in result.stderr and "RuntimeError: boom" in result.stderr


def test_an_error_in_a_stderr_silenced_block_still_propagates():
    code = """
import os
from envs.quiet import c_output_silenced
with c_output_silenced(stdout=False, stderr=True):
    os.write(2, b"hidden banner\\n")
    os.write(1, b"shown on stdout\\n")
    import a_module_that_does_not_exist
"""
    result = _run(code)
    assert result.returncode == 1
    assert result.stdout == "shown on stdout\n"
    assert "hidden banner" not in result.stderr
    assert "ModuleNotFoundError: No module named 'a_module_that_does_not_exist'" in result.stderr


def test_evaluation_worker_processes_exit_without_a_traceback():
    # Each worker's env is never closed; PyBullet's client used to disconnect in its destructor after the
    # interpreter had torn pybullet down, printing "Exception ignored ... TypeError" once per worker.
    result = _run("", "evaluate.py", "--policy", "random", "--scene", "D", "--n-chains", "2", "--workers", "2",
                  "--obs-mode", "state", "--no-progress")
    assert result.returncode == 0, result.stderr
    assert "Exception ignored" not in result.stderr and "Traceback" not in result.stderr, result.stderr
