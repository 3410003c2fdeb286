"""Packaging: the wheel holds the console scripts, the zoo configs, the committed checkpoints and the shipped
instruction embeddings, and its tools run from a fresh venv outside the clone (setup.cfg, tempo_cli/)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ("tempo-train", "tempo-evaluate", "tempo-record", "tempo-demo", "tempo-zoo")


# what the build reads; built from a copy, as setuptools' build/ folder in the clone would keep stale files
SOURCES = ("setup.cfg", "pyproject.toml", "README.md", "LICENSE", "tempo_sb3", "envs", "tempo_cli")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    source, out = tmp_path_factory.mktemp("source"), tmp_path_factory.mktemp("wheel")
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(ROOT / name, source / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet", "-w",
                    str(out), str(source)], check=True, capture_output=True, cwd=out)
    (found,) = out.glob("tempo_sb3-*.whl")
    return found


@pytest.fixture(scope="module")
def fresh_venv(wheel, tmp_path_factory) -> Path:
    """A new venv holding only the wheel; the dependencies are read from this venv's site-packages (a .pth line),
    which keeps the clone's editable install out of it."""
    venv = tmp_path_factory.mktemp("venv") / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = Path(subprocess.run([str(venv / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_path("
                                "'purelib'))"], check=True, capture_output=True, text=True).stdout.strip())
    (site / "dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "--no-deps",
                    "--no-index", "--quiet", str(wheel)], check=True, capture_output=True)
    return venv


def run(venv: Path, *command, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{venv / 'bin'}{os.pathsep}{os.environ['PATH']}", "PYTHONPATH": ""}
    return subprocess.run(command, capture_output=True, text=True, cwd=cwd, env=env, timeout=300)


def test_the_wheel_holds_the_tools_their_defaults_and_the_embeddings(wheel):
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
        scripts = archive.read(entry_points).decode()
    for path in ("tempo_cli/train.py", "tempo_cli/zoo_configs/tempo.yml", "tempo_cli/zoo_configs/flower_rl.yml",
                 "tempo_cli/checkpoints/sft_markov_abc_bottleneck/policy.pt",
                 "tempo_cli/checkpoints/sft_markov_abc_bottleneck/policy.pt.sha256",
                 "envs/data/instructions.json", "envs/data/instruction_embeddings.npz", "tempo_sb3/zoo.py"):
        assert path in names, f"{path} is not in {wheel.name}"
    assert all(f"{script} = " in scripts for script in SCRIPTS), scripts
    assert not any(name.startswith(("tests/", "experiments/", "results/")) for name in names)


def test_console_scripts_run_from_a_fresh_venv_outside_the_clone(fresh_venv, tmp_path):
    where = run(fresh_venv, "python", "-c", "import tempo_cli, tempo_sb3, envs; print(tempo_cli.__file__, "
                "tempo_sb3.__file__, envs.__file__)", cwd=tmp_path)
    assert where.returncode == 0, where.stderr
    assert all(str(fresh_venv) in path for path in where.stdout.split()), where.stdout  # not the clone's files
    for script in SCRIPTS:
        result = run(fresh_venv, script, "--help", cwd=tmp_path)
        assert result.returncode == 0 and "usage" in result.stdout.lower(), (script, result.stderr[-2000:])
    table = run(fresh_venv, "tempo-evaluate", "--policy", "random", "--scene", "D", "--n-chains", "1", "--obs-mode",
                "state", "--workers", "1", "--no-progress", "--json", "out.json", cwd=tmp_path)
    assert table.returncode == 0, table.stderr[-2000:]
    assert (tmp_path / "out.json").is_file() and "Avg. Len." in table.stdout


def test_the_installed_configs_find_the_installed_checkpoint_from_any_folder(fresh_venv, tmp_path):
    check = ("from pathlib import Path; from tempo_cli import ZOO_CONFIGS; from tempo_cli.train import check_config; "
             "entry = check_config(ZOO_CONFIGS / 'tempo.yml', 'CalvinReplica-D-v0', 'tempo'); "
             "assert Path(entry['pretrained']).is_file(), entry['pretrained']; print(entry['pretrained'])")
    result = run(fresh_venv, "python", "-c", check, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().startswith(str(fresh_venv))
