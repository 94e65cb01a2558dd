"""The rerun view: a valid .rrd with the robot, its ghost and the plots; replay and conversion from the MCAP."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import PAPER_URDF, joint, link, robot_xml
from rerun.chunk import RrdReader
from rerun.urdf import UrdfTree

from fdo_pin.campaigns.paper import PAPER_GAINS, paper_gains
from fdo_pin.cli import main
from fdo_pin.errors import FdoPinError, FdoPinWarning
from fdo_pin.experiment import run
from fdo_pin.model.catalog import CATALOG
from fdo_pin.model.robot import load_robot
from fdo_pin.runlog import open_run_log, replay
from fdo_pin.runlog.rerun_log import TIMELINE, _MovingJoint, camera, link_bounds
from fdo_pin.runlog.schema import scalar_entities, signal_topics
from fdo_pin.runlog.view_urdf import (
    GHOST_RGBA,
    GHOST_SCALE,
    ghost_view_urdf,
    robot_view_urdf,
)
from fdo_pin.sim.scenarios import make_scenario

CONTROLLER = "fdo-ntsmc"


def cli(argv: list[str]) -> int:
    """``fdo-pin ...`` exactly as the console script runs it."""
    return main(argv)


def logged_run(name: str, scenario_name: str, duration: float, folder: Path):
    robot = load_robot(name)
    scenario = dataclasses.replace(make_scenario(robot, scenario_name), duration=duration)
    with open_run_log(folder, robot.name, CONTROLLER) as log:
        outcome = run(robot, CONTROLLER, scenario, sinks=log.sinks)
    return outcome, log


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    return logged_run("paper_2dof", "paper", 1.5, tmp_path_factory.mktemp("paper"))


@pytest.fixture(scope="module")
def panda(tmp_path_factory):
    return logged_run("panda", "stress", 1.1, tmp_path_factory.mktemp("panda"))


def verify(rrd: Path) -> None:
    result = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "verify", str(rrd)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def chunks_by_entity(rrd: Path) -> dict[str, list]:
    chunks: dict[str, list] = {}
    for chunk in RrdReader(rrd).stream().to_chunks():
        chunks.setdefault(chunk.entity_path, []).append(chunk)
    return chunks


def temporal_column(chunks: list, column: str) -> list:
    """A component's rows over all temporal chunks of one entity, in simulation-time order."""
    rows = []
    for chunk in chunks:
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        rows += zip(batch.column("sim_time").cast("int64").to_pylist(), batch.column(column).to_pylist())
    return [value for _, value in sorted(rows, key=lambda row: row[0])]


def components(chunks: list) -> set[str]:
    return {name for chunk in chunks for name in chunk.to_record_batch().schema.names}


def check_view(rrd: Path, outcome, robot_name: str, link_component: tuple[str, str]) -> None:
    """The .rrd verifies and holds the robot, the ghost, every plot and the blueprint."""
    verify(rrd)
    chunks = chunks_by_entity(rrd)
    signals = outcome.record.signals
    for entity, (signal, _) in scalar_entities(signal_topics(outcome.summary["controller"],
                                                             outcome.summary["diagnostics"])).items():
        shown = f"{entity}/clipped" if signal == "tau_command" else entity  # the command within the limits
        assert "Scalars:scalars" in components(chunks[shown]), entity
    error = np.array(temporal_column(chunks[f"/fdo_pin/{outcome.summary['controller'].replace('-', '_')}/tracking_error"], "Scalars:scalars"))
    assert np.array_equal(error, signals["q"] - signals["q_ref"])
    link, component = link_component
    assert component in components(chunks[f"/robot/{robot_name}/visual_geometries/{link}/visual_0"])
    assert any(path.startswith(f"/reference_pose/{robot_name}/visual_geometries/") for path in chunks)
    assert RrdReader(rrd).blueprints(), "no default blueprint"
    statuses = [c.to_record_batch().column("status").to_pylist() for c in chunks["/__properties/fdo_pin_status"]]
    assert statuses == [[["complete"]]]


def test_live_rrd_holds_robot_ghost_plots_and_blueprint(paper):
    outcome, log = paper
    check_view(log.rrd_path, outcome, "paper_2dof", ("link1", "Cylinders3D:lengths"))


def test_robot_follows_q_and_ghost_follows_q_ref(paper):
    outcome, log = paper
    chunks = chunks_by_entity(log.rrd_path)
    for entity, signal, child in (("/robot", "q", "link2"), ("/reference_pose", "q_ref", "reference/link2")):
        transforms = chunks[f"{entity}/joint_transforms/joint2"]
        quaternions = np.array([row[0] for row in temporal_column(transforms, "Transform3D:quaternion")])
        angle = outcome.record.signals[signal][:, 1]  # joint2 turns about -y
        expected = np.stack([0 * angle, -np.sin(angle / 2), 0 * angle, np.cos(angle / 2)], axis=1)
        assert np.allclose(quaternions, expected, rtol=0, atol=1e-6)
        assert set(sum(temporal_column(transforms, "Transform3D:child_frame"), [])) == {child}


def test_panda_meshes_resolve_through_package_dirs(panda):
    outcome, log = panda
    check_view(log.rrd_path, outcome, "panda", ("panda_link3", "Asset3D:blob"))
    locked = chunks_by_entity(log.rrd_path)["/robot/locked_joints/panda_finger_joint1"]
    assert all(chunk.is_static for chunk in locked)


def test_view_urdfs_use_absolute_meshes_and_a_translucent_ghost():
    urdf = CATALOG["panda"].urdf_path
    text = urdf.read_text()
    robot = robot_view_urdf(text, urdf.parent, urdf)
    meshes = [mesh.get("filename") for mesh in robot.iter("mesh")]
    assert meshes and all(Path(name).is_absolute() and Path(name).is_file() for name in meshes)
    assert not list(robot.iter("collision")) and all("/visual/" in name for name in meshes)
    ghost = ghost_view_urdf(text, urdf.parent, urdf)
    ghost_meshes = [mesh.get("filename") for mesh in ghost.iter("mesh")]
    assert ghost_meshes and all("/collision/" in name and Path(name).is_file() for name in ghost_meshes)
    colours = {color.get("rgba") for visual in ghost.iter("visual") for color in visual.iter("color")}
    assert colours == {GHOST_RGBA} and float(GHOST_RGBA.split()[3]) < 1
    robot_scales = {mesh.get("scale") for mesh in robot_view_urdf(text, urdf.parent, urdf).iter("mesh")}
    assert robot_scales == {None} and {mesh.get("scale") for mesh in ghost.iter("mesh")} == {
        " ".join([repr(GHOST_SCALE)] * 3)}  # slightly larger than the robot: no z-fighting where they coincide


def test_ghost_primitives_are_scaled_about_their_origin():
    text = ('<robot name="r"><link name="a"><visual><geometry><box size="1 2 3"/></geometry></visual>'
            '<visual><geometry><cylinder radius="0.5" length="2"/></geometry></visual></link></robot>')
    ghost = ghost_view_urdf(text, None, "r")
    assert [float(x) for x in ghost.find(".//box").get("size").split()] == pytest.approx([1.03, 2.06, 3.09])
    cylinder = ghost.find(".//cylinder")
    assert (float(cylinder.get("radius")), float(cylinder.get("length"))) == pytest.approx((0.515, 2.06))


@pytest.mark.parametrize("name", ["ur5", "paper_2dof"])
def test_the_camera_frames_every_link_from_outside(name):
    import pinocchio as pin

    robot = load_robot(name)
    low, high = link_bounds(robot)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.pinocchio_q(np.zeros(robot.dof)))
    for placement in data.oMf:
        assert np.all(low - 1e-12 <= placement.translation) and np.all(placement.translation <= high + 1e-12)
    eye = camera((low, high))
    position = np.array(eye.position.as_arrow_array().to_pylist()[0])
    target = np.array(eye.look_target.as_arrow_array().to_pylist()[0])
    assert np.allclose(target, (low + high) / 2)
    assert np.linalg.norm(position - target) >= 2 * np.linalg.norm(high - low) / 2  # the whole box in view


def test_unfound_mesh_keeps_its_uri_and_is_said_in_one_note(tmp_path):
    found = tmp_path / "found.stl"
    found.write_bytes(b"solid x\nendsolid x\n")
    visual = '<visual><geometry><mesh filename="{}"/></geometry></visual>'
    text = ('<robot name="r"><link name="a">' + visual.format("package://nowhere/m.stl") + visual.format("gone.stl")
            + visual.format(found) + "</link></robot>")
    with pytest.warns(FdoPinWarning) as notes:
        meshes = [mesh.get("filename") for mesh in robot_view_urdf(text, tmp_path, "r.urdf").iter("mesh")]
    assert meshes == ["package://nowhere/m.stl", "gone.stl", str(found)]
    [note] = notes  # one note for the robot, however many meshes are missing
    assert str(note.message).startswith("r.urdf: 2 visual mesh(es) not found (first: package://nowhere/m.stl; ")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the ghost copy says nothing more, nor a URDF whose meshes are all found
        ghost_view_urdf(text, tmp_path, "r.urdf")
        robot_view_urdf('<robot name="r"><link name="a">' + visual.format(found) + "</link></robot>", None, "r.urdf")
    with pytest.raises(FdoPinError, match="malformed XML"):
        robot_view_urdf("<robot", None, "r.urdf")


def test_replay_save_converts_an_mcap_with_the_robot_from_its_attachment(tmp_path):
    arm = tmp_path / "arm"
    arm.mkdir()
    for source in (CATALOG["paper_2dof"].urdf_path, CATALOG["paper_2dof"].urdf_path.with_suffix(".toml")):
        shutil.copy(source, arm / source.name)
    outcome, log = logged_run(str(arm / "paper_2dof.urdf"), "paper", 1.5, tmp_path / "logs")
    shutil.rmtree(arm)  # from here on, the robot exists only in the log
    out = tmp_path / "replayed.rrd"
    assert cli(["replay", str(log.mcap_path), "--save", str(out)]) == 0
    check_view(out, outcome, "paper_2dof", ("link2", "Cylinders3D:radii"))


def test_replay_save_of_a_mesh_robot_finds_its_meshes(panda, tmp_path):
    outcome, log = panda
    out = tmp_path / "replayed.rrd"
    assert cli(["replay", str(log.mcap_path), "--save", str(out)]) == 0
    check_view(out, outcome, "panda", ("panda_link3", "Asset3D:blob"))


def test_replay_save_refuses_to_overwrite(paper, tmp_path, capsys):
    _, log = paper
    out = tmp_path / "taken.rrd"
    out.write_bytes(b"keep")
    assert cli(["replay", str(log.mcap_path), "--save", str(out)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "already exists" in error
    assert out.read_bytes() == b"keep"
    assert cli(["replay", str(log.rrd_path), "--save", str(tmp_path / "new.rrd")]) == 2
    assert not (tmp_path / "new.rrd").exists()


def test_replay_opens_the_viewer_on_the_rrd_or_on_a_converted_mcap(paper, monkeypatch):
    _, log = paper
    opened: list[list[str]] = []

    def fake_viewer(command, check):
        verify(Path(command[-1]))  # the file exists and is a valid recording while the viewer has it
        opened.append(command)
        return subprocess.CompletedProcess(command, 0)

    monkeypatch.setattr(replay, "subprocess", SimpleNamespace(run=fake_viewer))
    monkeypatch.setenv("DISPLAY", ":0")
    assert cli(["replay", str(log.rrd_path)]) == 0
    assert cli(["replay", str(log.mcap_path)]) == 0
    assert opened[0] == [sys.executable, "-m", "rerun_cli", str(log.rrd_path)]
    assert opened[1][:3] == [sys.executable, "-m", "rerun_cli"] and opened[1][3].endswith(f"{log.mcap_path.stem}.rrd")
    assert not Path(opened[1][3]).exists()  # the temporary conversion is removed afterwards


def test_replay_without_a_display_exits_1_in_one_line_without_starting_the_viewer(paper, monkeypatch, capfd):
    _, log = paper
    monkeypatch.setattr(replay, "subprocess", SimpleNamespace(run=lambda *a, **k: pytest.fail("viewer started")))
    monkeypatch.setattr(replay.sys, "platform", "linux")
    for name in replay.DISPLAY_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    for path in (log.rrd_path, log.mcap_path):
        assert cli(["replay", str(path)]) == 1  # rerun 0.41's viewer itself exits 0 there
        out, err = capfd.readouterr()
        assert out == "" and err == (f"fdo-pin: {path}: the viewer needs a display and there is none (DISPLAY, "
                                     "WAYLAND_DISPLAY, WAYLAND_SOCKET unset); `fdo-pin replay LOG.mcap --save "
                                     "OUT.rrd` converts without one\n")


def test_replay_refuses_other_files(tmp_path):
    other = tmp_path / "run.csv"
    other.write_text("t,q\n")
    assert cli(["replay", str(other)]) == 2
    assert cli(["replay", str(tmp_path / "missing.mcap")]) == 2


def test_ghost_and_robot_share_one_root_frame(paper):
    _, log = paper
    attachment = chunks_by_entity(log.rrd_path)["/reference_pose/attached_to_robot_base"][0].to_record_batch()
    assert attachment.column("Transform3D:parent_frame").to_pylist() == [["base_link"]]
    assert attachment.column("Transform3D:child_frame").to_pylist() == [["reference/base_link"]]


def test_joint_transform_columns_are_reruns_own(tmp_path):
    # rerun's URDF joint kinematics is the oracle: every joint type, a tilted axis, an origin with rpy
    path = tmp_path / "kinds.urdf"
    path.write_text(robot_xml(joint("turn", "base", "l1", axis="0.6 0 0.8"), link("l1"),
                              joint("slide", "l1", "l2", kind="prismatic", axis="0 0.8 -0.6"), link("l2"),
                              joint("spin", "l2", "l3", kind="continuous", axis="1 0 0"), link("l3")))
    tree = UrdfTree.from_file_path(path, "robot")
    values = np.linspace(-1.4, 1.4, 9)
    for name in ("turn", "slide", "spin"):
        urdf_joint = tree.get_joint_by_name(name)
        ours = {c.component_descriptor().component: c.as_arrow_array().to_pylist()
                for c in _MovingJoint(urdf_joint, "/robot").columns(values)}
        theirs = {c.component_descriptor().component: c.as_arrow_array().to_pylist()
                  for c in urdf_joint.compute_transform_columns(values, clamp=False)}
        assert ours.keys() == theirs.keys()
        for component, rows in theirs.items():
            if "frame" in component:
                assert ours[component] == rows, (name, component)
            else:  # float32 in the file; a quaternion and its negative are one rotation
                expected, got = np.array(rows, dtype=float), np.array(ours[component], dtype=float)
                sign = np.sign(np.sum(expected * got, axis=-1, keepdims=True)) if "quaternion" in component else 1
                assert np.allclose(got * sign, expected, rtol=0, atol=1e-6), (name, component)


LIMIT = 5.0  # N·m: the paper arm's sidecar limit lowered from 100, so that the stress scenario's command exceeds it


@pytest.fixture(scope="module")
def clipped(tmp_path_factory):
    """A 1 s stress run of the paper arm limited to LIMIT under the paper's gains (the designed ones,
    sized to the limit, keep within it), logged: (outcome, RunLog)."""
    folder = tmp_path_factory.mktemp("clipped")
    urdf = folder / PAPER_URDF.name
    urdf.write_bytes(PAPER_URDF.read_bytes())
    sidecar = PAPER_URDF.with_suffix(".toml").read_text()
    assert "effort_limit = 100.0" in sidecar
    urdf.with_suffix(".toml").write_text(sidecar.replace("effort_limit = 100.0", f"effort_limit = {LIMIT}"))
    robot = load_robot(str(urdf))
    scenario = dataclasses.replace(make_scenario(robot, "stress"), duration=1.0)
    with open_run_log(folder, robot.name, CONTROLLER) as log:
        outcome = run(robot, CONTROLLER, scenario, {**paper_gains(), "effort_limit": LIMIT}, PAPER_GAINS,
                      sinks=log.sinks)
    return outcome, log


def blueprint_views(rrd: Path) -> dict[str, dict[str, list]]:
    """The default blueprint as read back: view name -> its components (contents query, legend, y range)."""
    reader = RrdReader(rrd)
    [store] = reader.blueprints()
    by_entity: dict[str, dict[str, list]] = {}
    for chunk in reader.stream(store=store).to_chunks():
        batch = chunk.to_record_batch()
        by_entity.setdefault(chunk.entity_path, {}).update(
            {name: batch.column(name).to_pylist()[-1] for name in batch.schema.names if ":" in name})
    views = {}
    for entity, fields in by_entity.items():
        if "ViewBlueprint:display_name" in fields:
            parts = {key: value for sub, values in by_entity.items() if sub.startswith(entity + "/")
                     for key, value in values.items()}
            views[fields["ViewBlueprint:display_name"][0]] = {**fields, **parts}
    return views | {"/time_panel": by_entity["/time_panel"]}


def scalar_rows(chunks: list) -> tuple[np.ndarray, np.ndarray]:
    """An entity's temporal (sim_time ns, values) rows, in time order."""
    times, values = [], []
    for chunk in chunks:
        if not chunk.is_static:
            batch = chunk.to_record_batch()
            times += batch.column(TIMELINE).cast("int64").to_pylist()
            values += batch.column("Scalars:scalars").to_pylist()
    order = np.argsort(times, kind="stable")
    return np.array(times)[order], np.array(values, dtype=float)[order]


def test_the_torque_plot_shows_the_command_within_the_limit_and_marks_where_it_was_clipped(clipped):
    outcome, log = clipped
    command, applied = outcome.record.signals["tau_command"], outcome.record.signals["tau"]
    stamps = np.rint(outcome.record.t * 1e9).astype(np.int64)
    beyond = np.abs(command) > LIMIT
    assert beyond[:, 0].any() and beyond[:, 1].any()  # the run does ask for more than the drive has
    views = blueprint_views(log.rrd_path)
    [torque] = [view for name, view in views.items() if name.startswith("torque")]
    query = torque["ViewContents:query"]
    assert "/fdo_pin/fdo_ntsmc/torque_command" not in query  # the command as computed is the MCAP's, not the plot's
    chunks = chunks_by_entity(log.rrd_path)
    plotted = [entity for entity in chunks if any(
        entity == q or (q.endswith("/**") and entity.startswith(q[:-3])) for q in query)]
    assert len(plotted) == 2 + 2  # applied, clipped command, one marker entity per joint
    for entity in plotted:
        _, values = scalar_rows(chunks[entity])
        assert values.size and np.all(np.abs(values) <= LIMIT), entity  # nothing beyond the limit is drawn
    times, values = scalar_rows(chunks["/fdo_pin/fdo_ntsmc/torque_command/clipped"])
    assert np.array_equal(times, stamps) and np.array_equal(values, np.clip(command, -LIMIT, LIMIT))
    assert np.array_equal(scalar_rows(chunks["/joint_states/effort"])[1], applied)
    for index, joint_name in enumerate(("joint1", "joint2")):
        entity = f"/fdo_pin/fdo_ntsmc/torque_command/beyond_limit/{joint_name}"
        times, values = scalar_rows(chunks.get(entity, []))
        assert np.array_equal(times, stamps[beyond[:, index]])  # a marker at each clipped sample, and only there
        assert np.array_equal(values.ravel(), LIMIT * np.sign(command[beyond[:, index], index]))
        [static] = [c.to_record_batch() for c in chunks[entity] if c.is_static]
        assert static.column("SeriesPoints:names").to_pylist() == [[f"τ_cmd clipped {joint_name}"]]
    assert "ScalarAxis:range" not in torque  # the axis spans what is drawn: the applied range


def test_time_is_seconds_from_the_start_and_the_ghost_moves_with_the_robot(clipped):
    outcome, log = clipped
    stamps = np.rint(outcome.record.t * 1e9).astype(np.int64)
    chunks = chunks_by_entity(log.rrd_path)
    timelines = set()
    for entity, entity_chunks in chunks.items():
        for chunk in entity_chunks:
            if not chunk.is_static:
                batch = chunk.to_record_batch()
                timelines |= {name for name in batch.schema.names if ":" not in name and not name.startswith("rerun")}
                assert str(batch.schema.field(TIMELINE).type) == "duration[ns]", entity
    assert timelines == {TIMELINE}  # no wall-clock timeline: the view's time axis is the run's
    for entity in ("/robot/joint_transforms/joint1", "/reference_pose/joint_transforms/joint1",
                   "/fdo_pin/fdo_ntsmc/tracking_error"):
        times = sorted(t for c in chunks[entity] if not c.is_static
                       for t in c.to_record_batch().column(TIMELINE).cast("int64").to_pylist())
        assert times[0] == 0 and np.array_equal(times, stamps), entity  # the ghost's stamps are the robot's
    assert blueprint_views(log.rrd_path)["/time_panel"]["TimePanelBlueprint:timeline"] == [TIMELINE]
    plots = [view for view in blueprint_views(log.rrd_path).values() if view.get("ViewBlueprint:class_identifier") == [
        "TimeSeries"]]
    assert len(plots) == 5 and all(view["PlotLegend:visible"] == [False] and view["PlotLegend:corner"] == [1]
                                   for view in plots)  # hidden, top left when shown: no legend over the curves
