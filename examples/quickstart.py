"""fdo-pin from Python, end to end: the paper's arm, its dynamics, the controller, one step, a 2 s run.

Run: ``python examples/quickstart.py`` (about 10 s the first time: the closed loop is compiled and
cached; without a C compiler the Python plant runs it).
"""

import dataclasses

import numpy as np

import fdo_pin

robot = fdo_pin.load_robot("paper_2dof")  # the Section 6 arm shipped with fdo-pin, and its sidecar
print(f"{robot.name}: {robot.dof} joints {list(robot.joint_names)}")

dynamics = fdo_pin.dynamics_functions(robot)  # CasADi Functions of the nominal model
q, v = np.array([0.1, -0.2]), np.zeros(2)
print("M(q) =", np.array(dynamics.M(q)).round(6).tolist(), "kg m^2")
print("g(q) =", np.array(dynamics.g(q)).ravel().round(6).tolist(), "N m")

controller = fdo_pin.build_controller(robot, "fdo-ntsmc")  # FDO + adaptive NTSMC, one CasADi step
dt = 1e-3  # s, the control period
values = fdo_pin.controller_values(robot, controller, dt)  # designed for the arm (its sidecar sets no gains)
params = controller.layout.pack(values)
state = controller.initial_state(v, values)
q_ref, v_ref, a_ref = np.zeros(2), np.zeros(2), np.zeros(2)
tau, state, diagnostics, status = controller.step(q, v, q_ref, v_ref, a_ref, state, params)
print("one step: tau =", np.array(tau).ravel().round(6).tolist(), "N m, status", int(status))

scenario = fdo_pin.make_scenario(robot, "paper")  # Section 6: sine reference, friction, square wave
scenario = dataclasses.replace(scenario, duration=2.0, rms_start=1.0, rms_samples=None)  # RMS over [1, 2] s
outcome = fdo_pin.run(robot, "fdo-ntsmc", scenario)
print("2 s run of scenario", outcome.summary["scenario"], "with", outcome.summary["controller"] + ":")
print("rms =", outcome.summary["rms"], "rad")
print("max |e| after 1 s =", outcome.summary["max_abs_error_after_1s"], "rad")
