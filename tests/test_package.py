"""The package as a user gets it: a wheel built from this tree, installed into a fresh virtual
environment, used from a folder that is not the checkout.

The fresh environment gets the wheel with ``pip install --no-deps`` and sees the dependencies
(pin, casadi, ...) through a ``.pth`` line naming this environment's site-packages, plus copies of
that environment's own ``.pth`` hooks (cmeel's puts Pinocchio on the path) *except* the
``__editable__*`` ones, which would reach back into this checkout. That is a faithful test of the
wheel's contents: ``fdo_pin``, its modules and its data can only come from the wheel (the test
checks where they were found), and nothing is downloaded again. What it does not test is pip's
resolution of the dependencies, which the README's set-up command exercises in CI.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from conftest import needs_c_compiler

import fdo_pin

pytestmark = [needs_c_compiler, pytest.mark.slow]

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def wheel(tmp_path_factory) -> Path:
    """The wheel of this tree, built once per session from a clean copy of it (setuptools' in-tree
    ``build/`` could otherwise carry a module deleted since into the wheel)."""
    source, out = tmp_path_factory.mktemp("source") / "fdo-pin", tmp_path_factory.mktemp("wheel")
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "*.egg-info", "logs", "out", "__pycache__", ".pytest_cache"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", str(source), "-w", str(out)],
                   check=True, capture_output=True)
    [built] = out.glob("fdo_pin-*.whl")
    return built


@pytest.fixture(scope="session")
def installed(wheel, tmp_path_factory) -> dict:
    """A fresh venv holding only the wheel (dependencies through a .pth): its bin folder and env."""
    venv = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    parents = list(dict.fromkeys(Path(sysconfig.get_paths()[key]) for key in ("purelib", "platlib")))
    (site / "00-parent-environment.pth").write_text("".join(f"{path}\n" for path in parents))  # read first
    for hook in (hook for parent in parents for hook in parent.glob("*.pth")):
        if not hook.name.startswith("__editable__"):
            shutil.copy(hook, site / hook.name)
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                    str(wheel)], check=True, capture_output=True)
    cache = tmp_path_factory.mktemp("cache")  # the compiled backend builds from the wheel's code
    env = {**os.environ, "XDG_CACHE_HOME": str(cache), "PATH": f"{venv / 'bin'}{os.pathsep}{os.environ['PATH']}"}
    env.pop("PYTHONPATH", None)
    return {"bin": venv / "bin", "site": site, "env": env}


def run(installed: dict, cwd: Path, *command: str) -> subprocess.CompletedProcess:
    return subprocess.run(list(command), cwd=cwd, env=installed["env"], capture_output=True, text=True, check=False)


def test_the_wheel_holds_every_module_and_the_shipped_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {path.relative_to(ROOT).as_posix() for path in (ROOT / "fdo_pin").rglob("*.py")}
    assert modules and modules <= names, sorted(modules - names)  # a package missing from pyproject's list
    shipped = {f"fdo_pin/urdf/{path.name}" for path in (ROOT / "urdf").glob("*") if path.suffix in (".urdf", ".toml")}
    templates = {f"fdo_pin/codegen_templates/{path.name}" for path in (ROOT / "codegen").glob("*.in")}
    assert len(shipped) == 4 and len(templates) == 5 and shipped | templates <= names
    assert "fdo_pin/campaigns/paper_gains.toml" in names  # the paper's gains, read by `fdo-pin paper`
    assert not any(name.startswith(("urdf/", "codegen/")) for name in names)  # nothing at site-packages' top


def test_the_wheel_carries_the_licence(wheel):
    archive = zipfile.ZipFile(wheel)
    [metadata] = [name for name in archive.namelist() if name.endswith(".dist-info/METADATA")]
    fields = archive.read(metadata).decode().split("\n\n")[0].splitlines()
    assert "License-Expression: BSD-3-Clause" in fields and "License-File: LICENSE" in fields
    [licence] = [name for name in archive.namelist() if name.endswith(".dist-info/licenses/LICENSE")]
    assert archive.read(licence) == (ROOT / "LICENSE").read_bytes()


def test_the_installed_wheel_runs_from_another_folder(installed, tmp_path):
    where = run(installed, tmp_path, "python", "-c", "import fdo_pin.model.catalog as c; print(c.__file__, c.DEFAULT_TARGET)")
    module, default = where.stdout.split()
    assert Path(module).is_relative_to(installed["site"]) and Path(default).is_relative_to(installed["site"])

    version = run(installed, tmp_path, "fdo-pin", "--version")
    assert version.returncode == 0 and version.stdout.strip() == f"fdo-pin {fdo_pin.__version__}"

    robots = run(installed, tmp_path, "python", "-m", "fdo_pin", "robots", "--json")
    dof = {row["name"]: row["dof"] for row in json.loads(robots.stdout)}
    assert robots.returncode == 0 and dof["paper_2dof"] == 2 and dof["paper_3joint"] == 3

    sim = run(installed, tmp_path, "fdo-pin", "sim", "--no-log", "--duration", "1.5", "--json")
    assert sim.returncode == 0, sim.stderr
    summary = json.loads(sim.stdout)
    assert summary["robot"] == "paper_2dof" and summary["backend"] == "compiled" and len(summary["rms"]) == 2
    assert all(0 < value < 0.05 for value in summary["max_abs_error_after_1s"])

    codegen = run(installed, tmp_path, "fdo-pin", "codegen", "paper_2dof", "-o", "out")
    assert codegen.returncode == 0, codegen.stderr
    if shutil.which("make") is None or shutil.which("cc") is None:
        pytest.skip("make or cc is not installed: the generated folder is not built")
    make = run(installed, tmp_path, "make", "-C", "out")
    assert make.returncode == 0, make.stderr
    loop = run(installed, tmp_path, "out/closed_loop")
    assert loop.returncode == 0 and loop.stdout.startswith("rms:")
    assert all(0 < float(value) < 0.05 for value in loop.stdout.split()[1:])
