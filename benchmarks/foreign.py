"""URDFs other projects ship, unmodified: pybullet's iiwa, Panda and xArm6, and TIAGo's arm.

Run: ``python benchmarks/foreign.py`` where ``pybullet`` is importable (this benchmark installs
nothing: e.g. ``pip install --target DIR pybullet`` and ``PYTHONPATH=DIR``); without it, it says so
in one line and exits 0. TIAGo is example-robot-data's ``tiago.urdf`` by ``--chain
torso_fixed_link:arm_7_link``.

Per robot, through the CLI as a user runs it (``python -m fdo_pin``, default plant and controller):
``fdo-pin info`` (loads: its exit status; notes: a short form of each ``fdo-pin: note:`` line),
``fdo-pin check --json`` (tasks passed of the battery, the failed ones named) and ``fdo-pin sweep --runs 20 --json``
(random runs that held, i.e. finished within the tolerance; the seeds that missed it and the runs that failed).
A failed check task is information about the arm and the default gains, not a loading problem.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from common import print_table

from fdo_pin.model.catalog import example_robot_data_dir

SWEEP_RUNS = 20
# A short form of each kind of loading note (fdo_pin.model.robot), for the table.
NOTE_FORMS = (
    (r"link\(s\) (.*) have zero mass but a non-zero inertia", "massless frame(s) {}"),
    (r"mimic joint\(s\) locked [^:]*: (.*); --lock", "mimic locked {}"),
    (r"rotational inertia of link\(s\) (.*) breaks the triangle inequality", "triangle inequality {}"),
    (r"link\(s\) (.*) lighter than", "placeholder mass {}"),
    (r"^(.*): read as no limit", "no limit: {}"),
)


def foreign_robots(pybullet_data: Path) -> dict[str, list[str]]:
    """Robot name -> the ``fdo-pin`` target arguments (a URDF path, maybe a ``--chain``)."""
    return {
        "pybullet kuka_iiwa": [str(pybullet_data / "kuka_iiwa" / "model.urdf")],
        "pybullet franka_panda": [str(pybullet_data / "franka_panda" / "panda.urdf")],
        "pybullet xarm6": [str(pybullet_data / "xarm" / "xarm6_robot.urdf")],
        "TIAGo arm (example-robot-data)": [str(example_robot_data_dir() / "tiago_description" / "robots" / "tiago.urdf"),
                                           "--chain", "torso_fixed_link:arm_7_link"],
    }


def fdo_pin(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fdo_pin", *args], capture_output=True, text=True, check=False)


def short_notes(stderr: str) -> str:
    """The ``fdo-pin: note:`` lines of ``stderr`` in the short forms of :data:`NOTE_FORMS`."""
    notes = []
    for line in stderr.splitlines():
        if not line.startswith("fdo-pin: note: "):
            continue
        text = line.split(": ", 3)[-1]  # drop "fdo-pin: note: <urdf>: "
        for pattern, form in NOTE_FORMS:
            found = re.search(pattern, text)
            if found:
                notes.append(form.format(found.group(1)))
                break
        else:
            notes.append(text[:60])
    return "; ".join(notes) or "-"


def row(name: str, target: list[str]) -> dict[str, object]:
    info = fdo_pin("info", *target)
    if info.returncode != 0:
        return {"robot": name, "loads": f"no: {info.stderr.strip()[-80:]}", "check passed": "-",
                "sweep held": "-", "notes": "-"}
    check = fdo_pin("check", *target, "--json")
    sweep = fdo_pin("sweep", *target, "--runs", str(SWEEP_RUNS), "--json")
    try:
        tasks = json.loads(check.stdout)["controllers"][0]["tasks"]
        failed = [task["task"] for task in tasks if not task["passed"]]
        passed = f"{len(tasks) - len(failed)}/{len(tasks)}" + (f" (failed: {', '.join(failed)})" if failed else "")
    except (ValueError, KeyError, IndexError):
        passed = f"error: {check.stderr.strip()[-60:]}"
    try:
        entry = json.loads(sweep.stdout)["controllers"][0]
        held = f"{entry['held']}/{entry['runs']}" + (f" (missed: seeds {entry['missed']})" if entry["missed"] else "") + (
            f" (failed: {entry['failed']})" if entry["failed"] else "")
    except (ValueError, KeyError, IndexError):
        held = f"error: {sweep.stderr.strip()[-60:]}"
    return {"robot": name, "loads": "yes", "check passed": passed, "sweep held": held,
            "notes": short_notes(info.stderr)}


def main() -> int:
    """Print the table (module docstring); 0 without pybullet."""
    if importlib.util.find_spec("pybullet") is None or importlib.util.find_spec("pybullet_data") is None:
        print("pybullet is not importable: nothing to run (pip install pybullet, or put it on PYTHONPATH)")
        return 0
    import pybullet_data

    started = time.perf_counter()
    rows = [row(name, target) for name, target in foreign_robots(Path(pybullet_data.getDataPath())).items()]
    print(f"fdo-pin on foreign URDFs: info, check, sweep --runs {SWEEP_RUNS}; {os.cpu_count()} cores, "
          f"{time.perf_counter() - started:.0f} s, load average {os.getloadavg()[0]:.2f} at the end")
    print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
