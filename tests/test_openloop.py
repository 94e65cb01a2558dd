"""``fdo-pin openloop``: the controller run over a ROS 2 bag that MuJoCo recorded, not fdo-pin.

The bag: paper_3joint simulated in MuJoCo under a recorded torque (its own bias torque, damping and
sines) plus an unrecorded external torque d from t = 0.5 s, written with mcap-ros2-support's
writer as ``sensor_msgs/msg/JointState`` (ROS 2 CDR), its joints in another order than the URDF's,
the recorded torque as effort. The oracles: the controller step and observer called here on
MuJoCo's own arrays (URDF order, acceleration differenced by hand); MuJoCo's mass matrix for the
disturbance d should cause, M⁻¹ d; mcap_ros2's decoder for the output; a closed-loop fdo-pin run
for the ``--reference`` option.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="the bag is simulated by MuJoCo (the [mujoco] extra)")

from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from mcap_ros2.writer import Writer  # noqa: E402

from fdo_pin.campaigns.paper import PAPER_GAINS  # noqa: E402
from fdo_pin.cli import main  # noqa: E402
from fdo_pin.control.controllers import build_controller  # noqa: E402
from fdo_pin.control.gains import controller_values  # noqa: E402
from fdo_pin.model.robot import load_robot  # noqa: E402
from fdo_pin.runlog.reader import read_run_log  # noqa: E402
from fdo_pin.sim.mujoco_plant import mujoco_model  # noqa: E402

DT = 1e-3
DURATION = 1.5
EXTERNAL_FROM_S = 0.5
EXTERNAL_NM = np.array([3.0, -2.0, 1.0])  # applied by MuJoCo, not in the bag's effort
BAG_ORDER = [2, 0, 1]  # the bag names joint3, joint1, joint2
START_NS = 1_700_000_000_123_456_789

JOINT_STATE_MSGDEF = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


@pytest.fixture(scope="module")
def robot():
    return load_robot("paper_3joint")


@pytest.fixture(scope="module")
def recording(robot) -> dict[str, np.ndarray]:
    """MuJoCo at 10 substeps per 1 ms sample, torques held over each sample: q, q̇, the recorded effort,
    and M(q)⁻¹ d (rad/s²) from MuJoCo's mass matrix, in the URDF's joint order."""
    model = mujoco_model(robot)
    model.opt.timestep = DT / 10
    data = mujoco.MjData(model)
    qpos = [int(model.joint(name).qposadr[0]) for name in robot.joint_names]
    dof = [int(model.joint(name).dofadr[0]) for name in robot.joint_names]
    low, high = robot.position_range()
    data.qpos[qpos] = 0.5 * (low + high) + 0.1
    steps = int(round(DURATION / DT)) + 1
    out = {key: np.zeros((steps, robot.dof)) for key in ("q", "v", "effort", "minv_d")}
    mass = np.zeros((model.nv, model.nv))
    for k in range(steps):
        t = k * DT
        mujoco.mj_forward(model, data)
        q, v = data.qpos[qpos].copy(), data.qvel[dof].copy()
        effort = data.qfrc_bias[dof] - 2.0 * v + 0.3 * robot.effort_limit * np.sin(2 * np.pi * np.array([0.7, 1.1, 1.6]) * t)
        external = EXTERNAL_NM if t >= EXTERNAL_FROM_S else np.zeros(robot.dof)
        mujoco.mj_fullM(model, data, mass)
        out["q"][k], out["v"][k], out["effort"][k] = q, v, effort
        out["minv_d"][k] = np.linalg.solve(mass[np.ix_(dof, dof)], external)
        data.qfrc_applied[dof] = effort + external
        for _ in range(10):
            mujoco.mj_step(model, data)
    out["stamps_ns"] = START_NS + np.arange(steps, dtype=np.int64) * round(DT * 1e9)
    return out


def write_bag(path: Path, names: list[str], recording: dict, rows=slice(None), order=BAG_ORDER,
              topic: str = "/joint_states", edit=None) -> Path:
    """A ROS 2 bag of ``recording[rows]`` on ``topic``, joints in ``order`` named ``names[order]``, beside a
    std_msgs/String topic; ``edit(k, message)`` may change message k."""
    with open(path, "wb") as stream:
        writer = Writer(stream)
        schema = writer.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_MSGDEF)
        text = writer.register_msgdef("std_msgs/msg/String", "string data\n")
        writer.write_message("/chatter", text, {"data": "not a joint state"}, log_time=START_NS, publish_time=START_NS)
        stamps = recording["stamps_ns"][rows].tolist()
        for k, stamp in enumerate(stamps):
            message = {"header": {"stamp": {"sec": stamp // 10**9, "nanosec": stamp % 10**9}, "frame_id": "base"},
                       "name": [names[i] for i in order], **{
                           field: recording[key][rows][k, order].tolist()
                           for field, key in (("position", "q"), ("velocity", "v"), ("effort", "effort"))}}
            if edit is not None:
                message = edit(k, message)
            if message is not None:
                writer.write_message(topic, schema, message, log_time=stamp, publish_time=stamp, sequence=k)
        writer.finish()
    return path


def run_cli(*args: str) -> tuple[int, dict | None]:
    """``fdo-pin openloop ... --json``: exit status and the JSON document."""
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        status = main(["openloop", *args, "--json"])
    return status, json.loads(stdout.getvalue()) if stdout.getvalue() else None


@pytest.fixture(scope="module")
def bag(robot, recording, tmp_path_factory) -> Path:
    return write_bag(tmp_path_factory.mktemp("bag") / "arm.mcap", list(robot.joint_names), recording)


@pytest.fixture(scope="module")
def replay(bag, tmp_path_factory) -> tuple[dict, object]:
    """The command run once on the bag: its JSON document and its log read back."""
    status, document = run_cli("paper_3joint", str(bag), "--log-dir", str(tmp_path_factory.mktemp("logs")))
    assert status == 0
    return document, read_run_log(Path(document["log"]["mcap"]))


def central_differences(v: np.ndarray, dt: float) -> np.ndarray:
    """q̈ by hand: (q̇_{k+1} − q̇_{k−1}) / 2h inside, one-sided at both ends."""
    a = np.empty_like(v)
    a[1:-1] = (v[2:] - v[:-2]) / (2 * dt)
    a[0], a[-1] = (v[1] - v[0]) / dt, (v[-1] - v[-2]) / dt
    return a


def test_the_torque_is_the_step_on_the_bag_samples_mapped_by_name(robot, recording, replay):
    document, log = replay
    assert document["topic"] == "/joint_states" and document["samples"] == recording["q"].shape[0]
    assert document["dt"] == pytest.approx(DT, rel=1e-12) and log.run["joints"] == list(robot.joint_names)
    for signal, key in (("q", "q"), ("v", "v"), ("tau", "effort"), ("q_ref", "q"), ("v_ref", "v")):
        assert np.array_equal(log.signals[signal], recording[key]), signal  # URDF order, exact float64

    controller = build_controller(robot, "fdo-ntsmc")
    values = controller_values(robot, controller, DT)
    params = controller.layout.pack(values)
    assert log.run["parameters"] == controller.layout.unpack(params)  # the design point at the bag's period
    q, v, effort = recording["q"], recording["v"], recording["effort"]
    a = central_differences(v, DT)
    state = controller.initial_state(v[0], values)
    expected = {"tau_controller": [], "diagnostics": []}
    for k in range(q.shape[0]):
        tau, _, diagnostics, status = controller.step(q[k], v[k], q[k], v[k], a[k], state, params)
        assert int(status) == 0
        expected["tau_controller"].append(np.asarray(tau).ravel())
        expected["diagnostics"].append(np.asarray(diagnostics).ravel())
        state = np.asarray(controller.observe(q[k], v[k], q[k], v[k], effort[k], state, params)).ravel()
    diagnostics = np.array(expected["diagnostics"])
    n = robot.dof
    assert np.allclose(log.signals["tau_controller"], expected["tau_controller"], rtol=1e-9, atol=1e-9)
    for i, signal in enumerate(controller.diagnostics):
        assert np.allclose(log.signals[signal.name], diagnostics[:, i * n:(i + 1) * n], rtol=1e-9, atol=1e-9), signal
    assert np.allclose(log.signals["a_ref"], a, rtol=1e-9, atol=1e-9)


def test_the_observer_finds_the_torque_the_bag_does_not_record(robot, recording, replay):
    """MuJoCo moved the arm with effort + d; the nominal model is MuJoCo's, so T_d = M⁻¹ d and the FDO's Ω
    converges to it; with the recorded reference, τ_ctrl − effort = M0 (T_d − Ω) by the torque law."""
    _, log = replay
    t, signals, oracle = log.t, log.signals, recording["minv_d"]
    scale = np.abs(oracle).max()  # 57 rad/s² on joint1
    # q̈ is differenced (one-sided at the last sample) over torques held for a sample each, so it lags by half
    # a sample: h/2 × the jerk, 2.5 rad/s² in the 20 ms transients after t = 0 and after d starts (the damping
    # −2 q̇ in the effort on joint3's small inertia), 0.23 rad/s² elsewhere
    smooth = ((t > 0.03) & (t < EXTERNAL_FROM_S - 1.5 * DT)) | ((t > EXTERNAL_FROM_S + 0.03) & (t < t[-1]))
    assert np.abs(signals["td"] - oracle)[smooth].max() < 0.01 * scale
    before = (t > 0.05) & (t < EXTERNAL_FROM_S - DT)
    settled = t > EXTERNAL_FROM_S + 0.3
    assert np.abs(signals["omega"][before]).max() < 0.01 * scale  # measured: 0.33 rad/s²
    assert np.abs(signals["omega"] - oracle)[settled].max() < 0.03 * scale  # measured: 0.99 rad/s²
    assert np.abs(signals["omega"][settled]).min(axis=0).min() > 0.1 * np.abs(oracle[settled]).min(axis=0).min()
    mismatch = np.array([robot.mass_matrix(q) @ (td - omega)
                         for q, td, omega in zip(signals["q"], signals["td"], signals["omega"])])
    assert np.allclose(signals["tau_controller"] - signals["tau"], mismatch, rtol=1e-7, atol=1e-9)


def test_the_log_decodes_with_mcap_ros2_and_report_reads_it(robot, recording, replay, capsys):
    document, log = replay
    torque, estimate = "/fdo_pin/fdo_ntsmc/controller_torque", "/fdo_pin/fdo_ntsmc/disturbance_estimate"
    topics = {"/joint_states": [], torque: [], estimate: []}
    with open(document["log"]["mcap"], "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages(topics=list(topics)):
            names = decoded.name if channel.topic == "/joint_states" else decoded.layout.dim[0].label.split(",")
            assert list(names) == list(robot.joint_names)
            topics[channel.topic].append(decoded)
    assert np.array_equal([m.effort for m in topics["/joint_states"]], recording["effort"])
    assert np.array_equal([m.position for m in topics["/joint_states"]], recording["q"])
    assert np.array_equal([m.data for m in topics[torque]], log.signals["tau_controller"])
    assert np.array_equal([m.data for m in topics[estimate]], log.signals["omega"])
    assert Path(document["log"]["rrd"]).stat().st_size > 0
    assert main(["report", document["log"]["mcap"], "--json"]) == 0
    report = json.loads(capsys.readouterr().out)[0]
    assert report["status"] == "complete" and report["scenario"] == "openloop"
    estimation = np.sqrt(np.mean((log.signals["td"] - log.signals["omega"])[log.t >= 1.0 - 1e-12] ** 2, axis=0))
    assert np.allclose(report["disturbance_estimation_rms"], estimation, rtol=1e-12)


def _refused(capsys, log_dir: Path, *args: str) -> str:
    status = main(["openloop", "paper_3joint", *args, "--log-dir", str(log_dir)])
    err = capsys.readouterr().err
    assert status == 2 and err.startswith("fdo-pin: ") and err.count("\n") == 1, err
    assert not log_dir.exists()  # refused before any file
    return err


def test_joint_names_that_do_not_match_are_refused_naming_them(robot, recording, tmp_path, capsys):
    names = ["wrist" if name == "joint3" else name for name in robot.joint_names]
    bag = write_bag(tmp_path / "renamed.mcap", names, recording, slice(0, 50))
    err = _refused(capsys, tmp_path / "logs", str(bag))
    assert "/joint_states" in err and "missing ['joint3']" in err and "extra ['wrist']" in err


def _nan_position(k, message):
    if k == 7:
        message["position"][1] = float("nan")
    return message


@pytest.mark.parametrize("case, expected", [
    ("text", "is not an MCAP file"),
    ("strings only", "has no sensor_msgs/msg/JointState topic (its topics: /chatter)"),
    ("nan position", "position of joint 'joint1' is nan at sample 7"),
    ("one sample", "holds 1 message(s); open loop needs at least 2 samples"),
    ("dropped message", "header stamps are not uniform: sample 24 is -0.49 period(s) off the grid"),
    ("no effort", "effort is empty, for 3 joint names"),
])
def test_bad_bags_are_refused_in_one_line(robot, recording, tmp_path, capsys, case, expected):
    names, path = list(robot.joint_names), tmp_path / "bag.mcap"
    if case == "text":
        path.write_text("# not a bag\n")
    elif case == "strings only":
        write_bag(path, names, recording, slice(0, 50), topic="/chatter_twin", edit=lambda k, m: None)
    elif case == "nan position":  # joint1 is the bag's second column
        write_bag(path, names, recording, slice(0, 50), edit=_nan_position)
    elif case == "one sample":
        write_bag(path, names, recording, slice(0, 1))
    elif case == "dropped message":
        write_bag(path, names, recording, slice(0, 50), edit=lambda k, m: None if k == 25 else m)
    else:
        write_bag(path, names, recording, slice(0, 50), edit=lambda k, m: {**m, "effort": []})
    assert expected in _refused(capsys, tmp_path / "logs", str(path))


def test_a_closed_loop_log_replayed_against_its_reference_gives_its_estimate(tmp_path, capsys):
    """An fdo-pin run (pinocchio plant, CasADi step) replayed with ``--reference /reference``: the observer,
    advanced with the logged applied torque, gives the closed loop's Ω exactly, and the torque command
    differs only by the reference acceleration, analytic there and differenced here. The paper's gains,
    which never saturate on this run (the designed ones do at the start), on both."""
    gains = str(PAPER_GAINS)
    assert main(["sim", "paper_2dof", "--duration", "1", "--plant", "pinocchio", "--backend", "casadi",
                 "--config", gains, "--log-dir", str(tmp_path / "sim"), "--json"]) == 0
    closed = read_run_log(Path(json.loads(capsys.readouterr().out)["log"]["mcap"]))
    status, document = run_cli("paper_2dof", str(closed.path), "--reference", "/reference", "--config", gains,
                               "--log-dir", str(tmp_path / "open"))
    assert status == 0 and document["topic"] == "/joint_states" and document["reference"] == "/reference"
    replayed = read_run_log(Path(document["log"]["mcap"]))
    assert np.array_equal(replayed.signals["omega"], closed.signals["omega"])
    assert np.array_equal(replayed.signals["tau"], closed.signals["tau"])
    inside = slice(1, -1)  # central differences there; one-sided at the ends
    assert np.allclose(replayed.signals["a_ref"][inside], closed.signals["a_ref"][inside], rtol=0, atol=1e-5)
    assert np.allclose(replayed.signals["tau_command"][inside], closed.signals["tau_command"][inside], rtol=0,
                       atol=1e-5)
    assert np.abs(closed.signals["tau_command"] - closed.signals["tau"]).max() < 1e-9  # never saturated
    assert np.allclose(replayed.signals["tau_controller"][inside], closed.signals["tau"][inside], rtol=0, atol=1e-5)
