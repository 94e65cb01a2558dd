"""Hostile input, failing disks, interrupted and misbehaving campaigns: one test per case (the config's
gains: test_gains.py).

Each refusal is one line ``fdo-pin: <input>: <problem>`` on stderr with exit status 2 and nothing on
stdout; each fault (a full disk) leaves on disk what the README says and exits 1. The disk-full
tests mount a small tmpfs and skip, saying why, where that is not allowed.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import joint, link, robot_xml
from test_runlog_report import chunk_offsets, cut

from fdo_pin.cli import main
from fdo_pin.control.controllers import build_controller
from fdo_pin.control.controllers.base import INPUT_BOUND
from fdo_pin.deploy.codegen import c_identifier
from fdo_pin.errors import FdoPinError, FdoPinWarning, OutputError
from fdo_pin.experiment import run
from fdo_pin.model.dynamics import dynamics_functions
from fdo_pin.model.robot import COORDINATE_BOUND, MAX_LINKS, MAX_URDF_BYTES, load_robot
from fdo_pin.runlog import log_files, mcap_log, open_run_log
from fdo_pin.runlog.reader import read_run_log
from fdo_pin.sim.scenarios import make_scenario

TWO_LINK = robot_xml(joint("j1", "base", "l1"), link("l1"), joint("j2", "l1", "l2", axis="0 1 0"), link("l2"))
QUICK_RUN = ["--controller", "pd", "--duration", "0.05"]  # the native plant: the C symbols are the robot's


def cli(capfd, *args: str) -> tuple[int, str, str]:
    status = main([str(arg) for arg in args])
    out, err = capfd.readouterr()
    return status, out, err


def assert_refused(capfd, args, message: str) -> str:
    """Exit 2, nothing on stdout, one line on stderr naming the problem; returns that line."""
    status, out, err = cli(capfd, *args)
    assert status == 2, err
    assert out == "" and err.startswith("fdo-pin: ") and err.count("\n") == 1, err
    assert message in err, err
    return err


def fdo_pin_process(*args: str, prelude: str = "", **kwargs) -> subprocess.CompletedProcess:
    """``fdo-pin ARGS`` in a fresh process (``prelude``: Python run after importing the CLI)."""
    script = f"import sys\nfrom fdo_pin.cli import main\n{prelude}\nsys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True, text=True,
                          timeout=120, check=False, **kwargs)


@pytest.fixture(scope="module")
def log(paper_pd_log) -> Path:
    return paper_pd_log


@pytest.fixture
def tmpfs(tmp_path):
    """``mount(size)`` -> a fresh tmpfs of that size (unmounted afterwards); skips where mounting is refused."""
    mounted = []

    def mount(size: str) -> Path:
        folder = tmp_path / f"tmpfs{len(mounted)}"
        folder.mkdir()
        try:
            result = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                                    capture_output=True, text=True, check=False)
        except FileNotFoundError:
            pytest.skip("no mount command: the disk-full tests need a small tmpfs")
        if result.returncode != 0:
            pytest.skip(f"cannot mount a {size} tmpfs here ({result.stderr.strip() or 'not permitted'}): "
                        "the disk-full tests need one (run as root)")
        mounted.append(folder)
        return folder

    yield mount
    for folder in mounted:
        subprocess.run(["umount", str(folder)], check=False)


def flipped(path: Path, folder: Path, marker: bytes, offset: int, bits: int) -> Path:
    """A copy of ``path`` with ``bits`` flipped in the byte ``offset`` past the first ``marker``."""
    data = bytearray(path.read_bytes())
    data[data.index(marker) + len(marker) + offset] ^= bits
    copy = folder / f"flipped_{data.index(marker)}_{offset}_{bits}.mcap"
    copy.write_bytes(bytes(data))
    return copy


def metadata_value(key: str) -> bytes:
    """What precedes a metadata value in an MCAP file: its key, length-prefixed, and the value's length."""
    return len(key).to_bytes(4, "little") + key.encode()


# ---------------------------------------------------------------------------------------------------
# Group 2: inputs that crashed or hung


@pytest.mark.parametrize("stem, identifier", [("1robot", "robot_1robot"), ("a__b", "a_b"), ("ré bot", "re_bot"),
                                              ("my robot", "my_robot")])
def test_a_urdf_stem_that_is_no_c_identifier_simulates(capfd, tmp_path, stem, identifier):
    urdf = tmp_path / f"{stem}.urdf"
    urdf.write_text(TWO_LINK)
    status, out, err = cli(capfd, "sim", urdf, *QUICK_RUN, "--no-log")
    assert status == 0, err
    assert f"robot {stem}, controller pd" in out
    status, out, _ = cli(capfd, "info", urdf)
    assert status == 0 and f"C identifier (codegen, compiled steps): {identifier}\n" in out


def test_a_urdf_stem_that_is_no_c_identifier_generates_c_naming_it(capfd, tmp_path):
    urdf = tmp_path / "1 röbot__arm.urdf"
    urdf.write_text(TWO_LINK)
    status, out, err = cli(capfd, "codegen", urdf, "-o", tmp_path / "out", "--controller", "pd")
    assert status == 0, err
    header = (tmp_path / "out" / "robot_1_robot_arm_pd_step.h").read_text()
    assert "for robot '1 röbot__arm' (2 joints),\n * C identifier robot_1_robot_arm (symbols robot_1_robot_arm_pd_*)" in header
    assert (tmp_path / "out" / "robot_1_robot_arm_dynamics.c").is_file()


@pytest.mark.parametrize("name, identifier", [("fdo-ntsmc", "fdo_ntsmc"), ("_x__y_", "x_y"), ("日本", "robot"),
                                              ("", "robot"), ("9", "robot_9"), ("Ärm-2", "Arm_2")])
def test_c_identifier_gives_a_name_casadi_accepts(name, identifier):
    import casadi as ca

    assert c_identifier(name) == identifier
    q = ca.SX.sym("q")
    assert ca.Function(f"{identifier}_M", [q], [q]).name() == f"{identifier}_M"  # CasADi's own check


@pytest.mark.parametrize("duration", ["1e6", "1e9", "1e17", "1e300"])
def test_an_absurd_duration_is_refused_before_anything_is_allocated(capfd, duration):
    assert_refused(capfd, ["sim", "--duration", duration, "--no-log"], "GiB of memory")


@pytest.mark.parametrize("setting, message", [
    ("dt = 1e-9", "scenario dt = 1e-09 s is below 1e-06 s"),
    ("dt = 5e-324", "is below 1e-06 s"),
    ("substeps = 1e9", "10,001 samples × 1,000,000,000 substeps = 1e+13 plant substeps, more than the 1e+10"),
    ("substeps = 1e300", "plant substeps, more than the 1e+10"),
])
def test_an_absurd_dt_or_substeps_is_refused_up_front(capfd, tmp_path, setting, message):
    config = tmp_path / "run.toml"
    config.write_text(f"[scenario]\n{setting}\n")
    assert_refused(capfd, ["sim", "--config", config, "--no-log"], message)


@pytest.mark.parametrize("device, kind", [("/dev/zero", "a character device"), ("/dev/urandom", "a character device")])
def test_a_device_is_refused_without_reading_it(capfd, device, kind):
    if not os.path.exists(device):
        pytest.skip(f"no {device} on this machine")
    assert_refused(capfd, ["info", device], f"{device}: is {kind}, not a regular file")


def test_a_fifo_urdf_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "robot.urdf"
    os.mkfifo(fifo)
    result = fdo_pin_process("info", fifo)  # a hang here would hit the subprocess timeout
    assert result.returncode == 2 and result.stderr == f"fdo-pin: {fifo}: is a FIFO, not a regular file\n"


def test_a_fifo_sidecar_is_refused_naming_it(capfd, tmp_path):
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(TWO_LINK)
    os.mkfifo(tmp_path / "robot.toml")
    assert_refused(capfd, ["info", urdf], f"{tmp_path / 'robot.toml'}: is a FIFO, not a regular file")


def test_a_device_as_config_or_log_is_refused(capfd):
    assert_refused(capfd, ["sim", "--config", "/dev/zero", "--no-log"], "/dev/zero: is a character device")
    assert_refused(capfd, ["report", "/dev/zero"], "/dev/zero: is a character device")


def test_an_oversize_urdf_is_refused_reading_no_more_than_the_cap(capfd, tmp_path):
    urdf = tmp_path / "huge.urdf"
    with open(urdf, "wb") as sparse:  # no disk space used
        sparse.truncate(MAX_URDF_BYTES + 1)
    assert_refused(capfd, ["info", urdf], "is larger than 16 MiB, more than a URDF fdo-pin reads")


def test_a_urdf_with_more_links_than_the_limit_is_refused_at_once(capfd, tmp_path):
    fixed = "".join(f'<joint name="f{i}" type="fixed"><parent link="l1"/><child link="f{i}"/></joint><link name="f{i}"/>'
                    for i in range(MAX_LINKS))
    urdf = tmp_path / "many.urdf"
    urdf.write_text(robot_xml(joint("j1", "base", "l1"), link("l1"), fixed))
    assert_refused(capfd, ["info", urdf], f"{MAX_LINKS + 2} links, more than the {MAX_LINKS} fdo-pin builds")


@pytest.mark.parametrize("args", [["info", "paper_2dof"], ["report", "LOG"]])
def test_a_closed_pipe_ends_the_command_quietly(log, args):
    reading, writing = os.pipe()
    os.close(reading)  # `| head` that has already gone
    try:
        result = subprocess.run([sys.executable, "-m", "fdo_pin.cli", *[str(log) if a == "LOG" else a for a in args]],
                                stdout=writing, stderr=subprocess.PIPE, text=True, timeout=120, check=False)
    finally:
        os.close(writing)
    assert result.returncode == 141 and result.stderr == ""


@pytest.fixture(scope="module")
def paper():
    return load_robot("paper_2dof")


@pytest.mark.parametrize("call, source, problem", [
    (lambda r: load_robot(None), "target None", "expected str or os.PathLike, got NoneType"),
    (lambda r: load_robot(42), "target 42", "got int"),
    (lambda r: load_robot('<?xml version="1.0"?><robot name="x"/>'), "target", "is URDF text, not a path"),
    (lambda r: load_robot(""), "target ''", "empty"),
    (lambda r: load_robot("paper_3joint", lock={"joint3": math.nan}), "lock 'joint3'", "finite number"),
    (lambda r: load_robot("paper_3joint", lock={"joint3": None}), "lock 'joint3'", "got None"),
    (lambda r: load_robot("paper_3joint", lock={"joint3": 1e300}), "paper_3joint.urdf", "outside its limits"),
    (lambda r: load_robot("paper_3joint", lock=["joint3"]), "lock ['joint3']", "must be a mapping"),
    (lambda r: load_robot("paper_3joint", chain="base:tip"), "chain 'base:tip'", "must be a pair"),
    (lambda r: dynamics_functions("ur5"), "robot 'ur5'", "is a str, not a Robot"),
    (lambda r: dynamics_functions(r).M(np.zeros(3)), "M(q)", "needs 2 value(s), got 3"),
    (lambda r: dynamics_functions(r).M("q"), "M(q)", "must be 2 number(s), got str"),
    (lambda r: dynamics_functions(r).g([np.nan, 0.0]), "g(q)", "is not finite"),
    (lambda r: dynamics_functions(r).C(np.zeros(2)), "C(q, v)", "needs 2 argument(s), got 1"),
    (lambda r: dynamics_functions(r, name_prefix="1x"), "name_prefix '1x'", "not a valid function name"),
    (lambda r: build_controller("ur5", "pd"), "robot 'ur5'", "not a Robot"),
    (lambda r: build_controller(r, "pd").step(*[np.zeros(3)] * 5, np.zeros(0), np.zeros(1)), "pd(q)",
     "needs 2 value(s), got 3"),
])
def test_the_python_api_refuses_bad_arguments_naming_them(paper, call, source, problem):
    with pytest.raises(FdoPinError) as caught:
        call(paper)
    assert source in caught.value.source and problem in caught.value.problem
    assert "\n" not in str(caught.value)


def test_the_lock_bound_is_the_controller_steps_input_bound():
    assert COORDINATE_BOUND == INPUT_BOUND


def test_a_checked_function_still_computes_and_composes(paper):
    import casadi as ca

    dynamics = dynamics_functions(paper)
    assert np.allclose(np.array(dynamics.M([0.1, 0.2])), paper.mass_matrix(np.array([0.1, 0.2])))
    assert dynamics.M(q=np.zeros((1, 2)))["M"].shape == (2, 2)  # keyword, row vector
    assert dynamics.M(ca.SX.sym("q", 2)).shape == (2, 2)  # symbolic


# ---------------------------------------------------------------------------------------------------
# Group 3: inputs that were wrong but accepted


def test_swapped_position_limits_are_refused(capfd, tmp_path):
    urdf = tmp_path / "swapped.urdf"
    urdf.write_text(TWO_LINK.replace('lower="-1.5" upper="1.5"', 'lower="2" upper="-2"', 1))
    assert_refused(capfd, ["info", urdf], "joint 'j1' has lower limit 2 above its upper limit -2 (swapped?)")


def test_a_zero_velocity_limit_in_a_urdf_is_no_limit_with_a_note(tmp_path):
    urdf = tmp_path / "zero.urdf"
    urdf.write_text(TWO_LINK.replace('velocity="2"', 'velocity="0"', 1))
    with pytest.warns(FdoPinWarning, match='velocity="0" on j1: read as no limit') as notes:
        robot = load_robot(urdf)
    assert len(notes) == 1 and robot.velocity_limit.tolist() == [math.inf, 2.0]


def test_the_sidecar_says_no_limit_with_inf_and_refuses_zero(capfd, tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(TWO_LINK)
    urdf.with_suffix(".toml").write_text("[joints]\nvelocity_limit = [inf, 3.0]\n")
    assert load_robot(urdf).velocity_limit.tolist() == [math.inf, 3.0]
    urdf.with_suffix(".toml").write_text("[joints]\nvelocity_limit = 0\n")
    assert_refused(capfd, ["info", urdf], "velocity_limit must be within 0.001 ≤ velocity_limit ≤ 1000 rad/s or inf "
                                          "(no limit), got 0.0")


def test_an_inertia_breaking_the_triangle_inequality_is_accepted_with_a_note(tmp_path):
    urdf = tmp_path / "rod.urdf"
    urdf.write_text(robot_xml(joint("j1", "base", "l1"),
                              link("l1", inertia='ixx="1" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"')))
    with pytest.warns(FdoPinWarning, match=r"link\(s\) 'l1' breaks the triangle inequality .* by 98 % of it"):
        assert load_robot(urdf).dof == 1


def test_a_1e30_kg_link_is_refused_for_its_mass(capfd, tmp_path):
    urdf = tmp_path / "heavy.urdf"
    urdf.write_text(robot_xml(joint("j1", "base", "l1"), link("l1", mass="1e30")))
    assert_refused(capfd, ["info", urdf], "link 'l1' has mass 1e+30 kg, more than 100000 kg")


def test_a_1e_30_kg_link_is_accepted_with_a_note(tmp_path):
    urdf = tmp_path / "light.urdf"
    urdf.write_text(robot_xml(joint("j1", "base", "l1"), link("l1"), joint("j2", "l1", "l2"), link("l2", mass="1e-30")))
    with pytest.warns(FdoPinWarning, match=r"'l2' \(1e-30 kg\) lighter than 1e-09 kg"):
        assert load_robot(urdf).dof == 2


def test_repeated_joint_axes_are_refused_as_singular_not_as_massless(capfd, tmp_path):
    free = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'
    urdf = tmp_path / "twice.urdf"
    urdf.write_text(robot_xml(
        f'<joint name="a" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>{free}</joint>',
        '<link name="l1"/>',
        f'<joint name="b" type="revolute"><parent link="l1"/><child link="l2"/><axis xyz="0 0 1"/>{free}</joint>',
        link("l2")))
    assert_refused(capfd, ["info", urdf], "singular or ill-conditioned (eigenvalues")


def test_a_lock_far_outside_the_limits_is_refused(capfd, tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(TWO_LINK)
    assert_refused(capfd, ["sim", urdf, "--lock", "j2=-1e6", "--no-log"],
                   "cannot lock joint 'j2' at -1e+06: outside its limits [-1.5, 1.5]")


def test_a_lock_beyond_the_coordinate_bound_on_an_unbounded_joint_is_refused(capfd, tmp_path):
    urdf = tmp_path / "wheel.urdf"
    urdf.write_text(TWO_LINK.replace('type="revolute"', 'type="continuous"', 1))
    assert_refused(capfd, ["info", urdf, "--lock", "j1=1e9"], "cannot lock joint 'j1' at 1e+09: beyond ±1e+08")


def test_a_sidecar_that_is_a_directory_is_refused_not_ignored(capfd, tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(TWO_LINK)
    (tmp_path / "arm.toml").mkdir()
    assert_refused(capfd, ["info", urdf], f"{tmp_path / 'arm.toml'}: is a directory, not a regular file")


def test_locking_a_joint_says_the_sidecar_gains_are_sized_for_both(capfd, tmp_path):
    shipped = load_robot("paper_2dof")
    urdf = tmp_path / "paper_2dof.urdf"  # the paper arm with the paper's fuzzy sets in its sidecar
    urdf.write_bytes(shipped.urdf_path.read_bytes())
    sidecar = urdf.with_suffix(".toml")
    sidecar.write_text(f"{shipped.sidecar_path.read_text()}\n[controller]\n"
                       "fuzzy_centres = [-1.0, 0.0, 1.0, -1.0, 0.0, 1.0, -0.6, 0.0, 0.6, -0.6, 0.0, 0.6]\n"
                       "fuzzy_widths = [0.8, 0.8, 0.5, 0.5]\n")
    assert_refused(capfd, ["sim", urdf, "--lock", "joint2=0.5", "--no-log"],
                   f"{sidecar}: [controller] fuzzy_centres has 12 values, sized for the URDF's joints; with joint2 "
                   "locked, fdo-ntsmc on the 1 joint(s) left needs 6: give fuzzy_centres for them in a --config")
    config = tmp_path / "one_joint.toml"  # what the message asks for is enough
    config.write_text("[controller]\nfuzzy_centres = [-1.0, 0.0, 1.0, -0.6, 0.0, 0.6]\nfuzzy_widths = [0.8, 0.5]\n")
    for target, extra in ((urdf, ["--config", config]), ("paper_2dof", [])):  # the shipped sidecar sets no gains
        status, _, err = cli(capfd, "sim", target, "--lock", "joint2=0.5", *extra, "--plant", "pinocchio",
                             "--backend", "casadi", "--duration", "0.05", "--no-log")
        assert status == 0, err


# ---------------------------------------------------------------------------------------------------
# Group 4: faults that lost or corrupted results


def test_low_space_mid_run_closes_the_log_whole_and_keeps_the_summary(capfd, tmpfs, monkeypatch):
    folder = tmpfs("9m")  # 1 MiB of logs above the 8 MiB at which logging stops
    monkeypatch.setattr(log_files, "MIN_FREE_BYTES", 0)
    # the record alone passes 1 MiB within 8 s (about 0.3 MiB per simulated second, a chunk per batch),
    # whenever the view's writer flushes
    status, out, err = cli(capfd, "sim", "--controller", "pd", "--duration", "8",
                           "--log-dir", folder)
    assert status == 1
    assert "saturated fraction" in out  # the run's summary
    [mcap] = folder.glob("*.mcap")
    assert err.startswith(f"fdo-pin: {mcap}: logging stopped: only ") and err.count("\n") == 1
    assert " MiB free; the record is kept up to t = " in err and err.endswith(" s, marked incomplete\n")
    record = read_run_log(mcap)
    assert record.status.startswith("incomplete: logging stopped at t = ") and not record.truncated
    assert 0.2 < record.recovered_until_s < 8.0
    assert mcap.with_suffix(".rrd").stat().st_size > 0  # the view, closed whole as well


def test_a_write_failing_mid_run_cuts_the_record_back_to_its_last_chunk_and_marks_it(tmpfs, monkeypatch):
    folder = tmpfs("1m")  # no reserve: the MCAP writer itself meets ENOSPC (a disk another process filled)
    monkeypatch.setattr(log_files, "MIN_FREE_BYTES", 0)
    monkeypatch.setattr(log_files, "LOW_SPACE_BYTES", 0)
    robot = load_robot("paper_2dof")
    with open_run_log(folder, robot.name, "pd", rrd=False) as opened:
        outcome = run(robot, "pd", dataclasses.replace(make_scenario(robot, "paper"), duration=4.0), sinks=opened.sinks)
    assert outcome.summary["duration"] == 4.0 and outcome.record.t.size == 4001  # the run itself is whole
    assert opened.problem.startswith("logging stopped: cannot write the run log (No space left on device); ")
    assert opened.problem.endswith("the record is cut back to its last complete chunk and marked incomplete")
    [mcap] = folder.iterdir()
    record = read_run_log(mcap)
    assert record.status.startswith("incomplete: a write failed at t = ") and not record.truncated
    assert record.recovered_until_s < 4.0 and record.status.endswith(f"t = {record.recovered_until_s:.3f} s")


def test_replay_save_on_a_nearly_full_disk_writes_nothing(tmpfs, log):
    folder = tmpfs("300k")
    result = fdo_pin_process("replay", log, "--save", folder / "view.rrd")
    assert result.returncode == 1
    assert result.stderr == (f"fdo-pin: {folder / 'view.rrd'}: only 0.3 MiB free; a view is not written into the "
                             "last 8 MiB of a disk, nothing was left\n")
    assert list(folder.iterdir()) == []


def test_codegen_on_a_full_disk_leaves_nothing(capfd, tmpfs):
    folder = tmpfs("40k")
    status, out, err = cli(capfd, "codegen", "paper_2dof", "-o", folder / "out", "--controller", "pd")
    assert status == 1 and out == ""
    assert err.startswith(f"fdo-pin: {folder / 'out'}: cannot write the generated code (") and err.count("\n") == 1
    assert err.endswith("); nothing was written\n")  # ENOSPC, or CasADi's own unchecked write found short
    assert list(folder.iterdir()) == []


@pytest.mark.parametrize("key, offset, bits", [
    ("rms_start", 0, 0x01),  # 2.0 -> 3.0
    ("rms_samples", 0, 0x01),  # 641 -> 741
    ("dt", 4, 0x02),  # 0.001 -> 0.003
    ("rms_start", 0, 0x10),  # 2.0 -> ".0: no longer JSON
])
def test_a_flipped_bit_in_the_run_metadata_refuses_the_log(capfd, log, tmp_path, key, offset, bits):
    damaged = flipped(log, tmp_path, metadata_value(key), 4 + offset, bits)
    assert_refused(capfd, ["report", damaged], f"{damaged}: metadata 'fdo_pin.run' fails its SHA-256 check")


def test_a_flipped_bit_in_the_status_record_refuses_the_log(capfd, log, tmp_path):
    damaged = flipped(log, tmp_path, metadata_value("status"), 4 + 1, 0x01)  # "complete" -> "bomplete"
    assert_refused(capfd, ["report", damaged], "metadata 'fdo_pin.status' fails its SHA-256 check")


def test_a_log_without_checksums_is_read_with_a_note_and_broken_json_refused(capfd, tmp_path, monkeypatch):
    monkeypatch.setattr(mcap_log, "seal", lambda strings: strings)  # a log written before the checksums
    robot = load_robot("paper_2dof")
    with open_run_log(tmp_path, robot.name, "pd", rrd=False) as opened:
        run(robot, "pd", dataclasses.replace(make_scenario(robot, "paper"), duration=1.2), sinks=opened.sinks)
    status, out, err = cli(capfd, "report", opened.mcap_path)
    assert status == 0 and "rms" in out
    assert err == (f"fdo-pin: {opened.mcap_path}: its metadata has no checksums (a log written before fdo-pin sealed "
                   "them): the settings its figures use are not verified\n")
    broken = flipped(opened.mcap_path, tmp_path, metadata_value("rms_start"), 4, 0x10)
    assert_refused(capfd, ["report", broken], "metadata 'fdo_pin.run' is not valid JSON (")


def test_damaged_framing_in_the_middle_skips_to_the_next_chunk(capfd, log, tmp_path):
    data = bytearray(log.read_bytes())
    data[chunk_offsets(log)[3] + 1 + 5] ^= 0xFF  # chunk 3's record length: now past the end of the file
    damaged = tmp_path / "framing.mcap"
    damaged.write_bytes(bytes(data))
    record = read_run_log(damaged)
    assert record.lost_spans_s == ((0.5, 0.749),) and not record.truncated and record.t.size == 2001 - 250
    status, _, err = cli(capfd, "report", damaged)
    assert status == 1 and err.count("\n") == 1 and "samples lost: t = 0.500 to 0.749 s; the rest is kept" in err


def test_replay_save_of_a_truncated_log_says_so_as_report_does(capfd, log, tmp_path):
    truncated = cut(log, chunk_offsets(log)[6] + 200, tmp_path)
    status, out, err = cli(capfd, "replay", truncated, "--save", tmp_path / "view.rrd")
    assert status == 0 and out == f"wrote {tmp_path / 'view.rrd'}\n" and (tmp_path / "view.rrd").stat().st_size > 0
    assert err == f"fdo-pin: {truncated}: truncated log (no end record); what is read ends at t = 1.249 s\n"


def test_replay_save_of_a_damaged_log_names_the_lost_span(capfd, log, tmp_path):
    damaged = flipped(log, tmp_path, b"", chunk_offsets(log)[3] + 120, 0xFF)
    status, _, err = cli(capfd, "replay", damaged, "--save", tmp_path / "view.rrd")
    assert status == 0 and err.count("\n") == 1 and "samples lost: t = 0.500 to 0.749 s" in err


# ---------------------------------------------------------------------------------------------------
# Campaigns (sweep, tune) under hostile input and interruption, and what users of the logs meet


def _no_cluster(*_, **__):
    raise AssertionError("a cluster was started for bad input")


@pytest.fixture
def no_cluster(monkeypatch):
    monkeypatch.setattr("fdo_pin.campaigns.cluster.dask_client", _no_cluster)
    monkeypatch.setattr("fdo_pin.config.available_memory_bytes", lambda: 4 * 2**30)  # a 4 GiB machine


@pytest.mark.parametrize("args, message", [
    (["sweep", "paper_2dof", "--first-seed", "18446744073709551615"], "argument --first-seed: expected an integer in"),
    (["sweep", "paper_2dof", "--first-seed", str(2**63 - 1), "--runs", "2"], "go past 9223372036854775807"),
    (["tune", "paper_2dof", "-o", "T.toml", "--seed", str(2**64)], "argument --seed: expected an integer in [0, 4294967295]"),
])
def test_seeds_out_of_range_are_refused_before_any_run(capfd, tmp_path, no_cluster, args, message):
    args = [a.replace("T.toml", str(tmp_path / "t.toml")) for a in args]
    try:
        status = main(args)
    except SystemExit as exit_:  # argparse's own refusal (one line: OneLineArgumentParser)
        status = exit_.code
    out, err = capfd.readouterr()
    assert status == 2 and out == "" and err.startswith("fdo-pin: ") and err.count("\n") == 1 and message in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, source, message", [
    (["sweep", "paper_2dof", "--runs", "1000000000"], "--runs", "1000000000 runs × 1 controller(s) need about 7.63e+03 GiB"),
    (["tune", "paper_2dof", "--held-out", "1000000000"], "--held-out", "2 × 1000000000 held-out runs need"),
    (["tune", "paper_2dof", "--trials", "1000000000"], "--trials", "1000000000 trials need"),
    (["tune", "paper_2dof", "--runs-per-trial", "1000000"], "--runs-per-trial", "4 trials × 1000000 runs at once need"),
    (["sweep", "paper_2dof", "--workers", "1000"], "--workers", "1000 worker processes need about 250 GiB"),
])
def test_campaigns_that_cannot_fit_in_memory_are_refused_up_front(capfd, tmp_path, no_cluster, args, source, message):
    if args[0] == "tune":
        args = [*args, "-o", str(tmp_path / "t.toml")]
    err = assert_refused(capfd, args, message)
    assert err.startswith(f"fdo-pin: {source}: ") and "GiB are available" in err
    assert list(tmp_path.iterdir()) == []


def test_a_sweep_run_too_large_for_memory_is_refused_before_dispatch(capfd, tmp_path, no_cluster):
    config = tmp_path / "long.toml"
    config.write_text("[scenario]\nduration = 1e6\n")
    assert_refused(capfd, ["sweep", "paper_2dof", "--config", config], f"{config}: 1e+06 s at dt = 0.001 s is")


def test_a_scenario_seed_is_refused_where_it_cannot_apply(capfd, tmp_path, no_cluster):
    config = tmp_path / "seeded.toml"
    config.write_text("[scenario]\nseed = 5\n")
    for args in (["sim", "paper_2dof", "--scenario", "random", "--no-log"], ["sweep", "paper_2dof"]):
        assert_refused(capfd, [*args, "--config", config], "scenario seed does not apply to the random scenario")
    status, _, err = cli(capfd, "sim", "paper_2dof", "--scenario", "stress", "--controller", "pd", "--duration", "0.05",
                         "--config", config, "--no-log", "--json")  # a fixed scenario: its noise's seed, applied
    assert status == 0, err


def test_the_campaigns_install_hint_speaks_to_wheel_users(capfd, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` raises ImportError
    err = assert_refused(capfd, ["sweep", "paper_2dof"], "pip install 'fdo-pin[campaigns]'")
    assert err.startswith("fdo-pin: dask: campaigns need the campaigns extra")


@pytest.mark.parametrize("address, message", [
    ("tls://127.0.0.1:8786", "fdo-pin connects to tcp:// schedulers only, not tls://"),
    ("ucx://127.0.0.1:8786", "fdo-pin connects to tcp:// schedulers only, not ucx://"),
    ("tcp://127.0.0.1", "expected tcp://HOST:PORT"),
])
def test_a_scheduler_address_fdo_pin_cannot_use_is_one_line(capfd, no_cluster, address, message):
    assert_refused(capfd, ["sweep", "paper_2dof", "--scheduler", address], f"fdo-pin: {address}: {message}")


def test_a_scheduler_that_accepts_and_never_answers_is_one_line(capfd, monkeypatch):
    import socket

    from fdo_pin.campaigns import cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        address = f"tcp://127.0.0.1:{silent.getsockname()[1]}"
        with pytest.raises(FdoPinError) as refused:  # a hang would never return here
            with cluster.dask_client(address):
                pass
    assert refused.value.source == address and "did not answer within 1 s" in refused.value.problem


def test_a_scheduler_without_workers_is_one_line(monkeypatch, tmp_path):
    import socket
    import time

    from fdo_pin.campaigns import cluster

    monkeypatch.setattr(cluster, "WORKER_WAIT_S", 1.0)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    dask = Path(sys.executable).parent / "dask"
    scheduler = subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                  "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120  # only against a hang
        while socket.socket().connect_ex(("127.0.0.1", port)) != 0:
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.05)
        with pytest.raises(FdoPinError, match=r"the Dask scheduler has no worker \(waited 1 s"):
            with cluster.dask_client(f"tcp://127.0.0.1:{port}"):
                pass
    finally:
        scheduler.kill()
        scheduler.wait()


def test_dask_port_8787_taken_is_no_note_and_no_clash(capfd):
    import socket

    with socket.socket() as taken:
        try:
            taken.bind(("127.0.0.1", 8787))
        except OSError:
            pass  # another process holds it already: the same situation
        taken.listen()
        status, out, err = cli(capfd, "sweep", "paper_2dof", "--runs", "1", "--workers", "1", "--tolerance", "1")
    assert status == 0 and err == "" and "runs, held, failed" in out


def test_ctrl_c_while_the_modules_load_is_one_line(tmp_path):
    hook = ("import os, signal, sys\n"
            "class Interrupting:\n"  # Ctrl-C as fdo-pin's run-log modules are imported
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'fdo_pin.runlog.commands':\n"
            "            os.kill(os.getpid(), signal.SIGINT)\n"
            "        return None\n"
            "sys.meta_path.insert(0, Interrupting())\n"
            "import runpy\n"
            "sys.argv = ['fdo-pin', 'info', 'paper_2dof']\n"
            "runpy.run_module('fdo_pin', run_name='__main__')\n")
    result = subprocess.run([sys.executable, "-c", hook], capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 130 and result.stderr == "fdo-pin: interrupted\n" and result.stdout == ""


def test_check_log_dir_on_a_read_only_folder_is_refused_up_front(capfd, tmp_path, monkeypatch):
    import errno

    from fdo_pin.runlog import log_files

    def read_only(folder, make_folder=False):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(log_files, "probe_folder", read_only)
    monkeypatch.setattr("fdo_pin.campaigns.check.run_battery", _no_cluster)
    assert_refused(capfd, ["check", "paper_2dof", "--controller", "pd", "--log-dir", tmp_path / "logs"],
                   f"{tmp_path / 'logs'}: cannot be written (Read-only file system)")


def test_a_result_that_appears_during_the_campaign_is_kept_under_its_partial_name(tmp_path):
    from fdo_pin.campaigns.results import write_text_result

    path = tmp_path / "tuned.toml"
    assert write_text_result(path, "a = 1\n", complete=True) == path and path.read_text() == "a = 1\n"
    other = tmp_path / "other.toml"
    assert write_text_result(other, "b = 2\n", complete=False) == tmp_path / "other.partial.toml"
    assert not other.exists()
    later = tmp_path / "later.toml"

    from fdo_pin.campaigns import results

    real_link = os.link

    def link(source, target):  # the file appears between the write and the move (another process)
        Path(target).write_text("theirs")
        return real_link(source, target)

    try:
        os.link = link
        with pytest.raises(OutputError, match="appeared while the campaign ran and is not overwritten"):
            write_text_result(later, "c = 3\n", complete=True)
    finally:
        os.link = real_link
    assert later.read_text() == "theirs" and results.partial_path(later).read_text() == "c = 3\n"


def test_tune_stopped_mid_search_writes_only_the_partial_name_and_says_so(tmp_path):
    from test_sweep import GATED_RUNS

    folder = tmp_path / "gated"
    folder.mkdir()
    (folder / "sitecustomize.py").write_text(GATED_RUNS)
    gate = tmp_path / "gate"  # never opened: trial 0's two runs, then every run waits
    environment = {**os.environ, "FDO_PIN_TEST_GATE": str(gate), "FDO_PIN_TEST_FREE_RUNS": "2",
                   "PYTHONPATH": os.pathsep.join([str(folder), *filter(None, [os.environ.get("PYTHONPATH")])])}
    output = tmp_path / "tuned.toml"
    tune = subprocess.Popen([sys.executable, "-m", "fdo_pin", "tune", "paper_2dof", "-o", str(output), "--trials", "9",
                             "--runs-per-trial", "2", "--held-out", "2", "--workers", "1", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=environment)
    started = Path(f"{gate}.started")
    try:
        import time

        deadline = time.monotonic() + 600  # only against a hang: the wait is for an event
        while not (started.exists() and len(started.read_text().split()) >= 3):  # trial 1 started: trial 0 is told
            assert time.monotonic() < deadline and tune.poll() is None, "tune did not reach trial 1"
            time.sleep(0.05)
        tune.send_signal(__import__("signal").SIGTERM)
        stdout, stderr = tune.communicate(timeout=600)
    finally:
        tune.kill()
    import json

    assert tune.returncode == 130, stderr
    document = json.loads(stdout)
    assert document["stopped"] == "interrupted" and document["held_out"] is None
    partial = tmp_path / "tuned.partial.toml"
    assert not output.exists() and document["output"] == str(partial)
    header = partial.read_text().splitlines()
    assert "INCOMPLETE: the search stopped after 1 of 9 trials (interrupted); best of those" in header[0]
    assert any("INCOMPLETE: the held-out comparison was not run" in line for line in header)
    from fdo_pin.config import load_config

    assert "fdo-ntsmc" in load_config(partial).controller  # a usable --config all the same
