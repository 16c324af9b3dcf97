"""The robot bridge over loopback Zenoh (sgenv.bridge, sgenv.messages).

A controller written only against the bridge (RobotBridgeClient +
run_planner_controller) drives the simulated robot; the same commands executed
in process give bit-identical states, so the bridge adds nothing but transport.

The robot's limits (sgenv.limits): each probe that once got through -- a 50 m/s
command, a 1e6 N force target, a 1e6 s duration -- is refused with the limit
named and never executed; a long legal command runs in control-period slices
while state queries are answered; a command stream that stops brings the hand to
rest within one control period.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import jsonschema
import numpy as np
import pytest

from planner_service.core.hfvc import Hfvc
from planner_service.core.local import LocalPlanner
from planner_service.core.scene import load_scene
from planner_service.service.messages import MessageError, decode, encode, json_schema
from sgenv.bridge import (
    BridgeError,
    CommandRefusedError,
    RobotBridgeClient,
    SimRobotServer,
    robot_keys,
    run_planner_controller,
)
from sgenv.control import HybridForceVelocityController, execute
from sgenv.limits import RobotLimits
from sgenv.loop import ask, free_loopback_endpoint
from sgenv.messages import HfvcCommand, RobotState
from sgenv.sim import SharedGraspSim

TIMEOUT_S = 10.0
L = 0.15
PERIOD = 0.02
# Default limits but a command time-out no controller here can trip: these tests count
# simulated periods, which a time-out stop (wall time while the robot waits) would add to.
LOCKSTEP = RobotLimits(command_timeout_s=3600.0)


@pytest.fixture()
def robot():
    endpoint = free_loopback_endpoint()
    server = SimRobotServer(
        SharedGraspSim(load_scene("finger-slide")), "sim", listen=(endpoint,), limits=LOCKSTEP
    ).start()
    client = RobotBridgeClient("sim", endpoint, timeout=TIMEOUT_S)
    client.wait_for_robot()
    yield server, client
    client.close()
    server.close()
    server.sim.close()


@pytest.fixture(scope="module")
def planner():
    p = LocalPlanner()
    p.warm_up()
    return p


def test_keys():
    assert robot_keys("arm1") == {
        "command": "sharedgrasp/robot/arm1/command",
        "state": "sharedgrasp/robot/arm1/state",
        "reset": "sharedgrasp/robot/arm1/reset",
    }
    with pytest.raises(ValueError, match="name"):
        robot_keys("a/b")


def test_planner_controller_over_the_bridge_matches_the_sim(robot, planner):
    server, client = robot
    scene = load_scene("finger-slide")
    records = run_planner_controller(client, scene, planner, 8)
    assert [r.planned_mode for r in records] == ["llf"] * 8
    assert all(r.realized_mode == "llf" for r in records[1:])
    # the same commands in process: identical states
    sim = SharedGraspSim(scene)
    ctl = HybridForceVelocityController.for_sim(sim)
    for record, seq in zip(records, range(1, 9), strict=True):
        assert (
            record.state.command_sequence == seq
            and record.state.command_elapsed_s == pytest.approx(0.02)
        )
    states = []
    for cmd_msg in _commands_sent(records, scene, planner):
        states.append(execute(sim, ctl, cmd_msg))
    for record, st in zip(records, states, strict=True):
        assert record.state.hand_pose == st.hand_pose.tolist()
        assert record.state.hand_wrench == st.hand_wrench.tolist()
    sim.close()
    # the robot moved the block left at the goal's 0.1 m/s (8 periods = 0.16 s)
    x0 = scene.object.pose.position[0]
    assert records[-1].state.object_pose[0] - x0 == pytest.approx(-0.1 * 0.16, rel=0.1)
    assert server.executed == 8 and server.rejected == 0


def _commands_sent(records, scene, planner):
    """Re-derive each period's command from the state the controller saw (deterministic planner)."""
    from planner_service.core.scene import scene_to_dict
    from planner_service.core.wrench_stamping import Selection
    from planner_service.service.messages import PlanRequest
    from sgenv.geometry import current_scene

    seen = [None] + [r.state for r in records[:-1]]
    for st in seen:
        if st is None:
            obj, hand = (
                np.array([*scene.object.pose.position, 0.0]),
                np.array([*scene.hand.position, 0.0]),
            )
        else:
            obj, hand = np.array(st.object_pose), np.array(st.hand_pose)
        now = current_scene(scene, obj, hand, finger_radius=0.005)
        reply = ask(planner, PlanRequest(request_id="x", scene=scene_to_dict(now.scene)))
        yield Selection.from_dict(reply.selection_dict()).best.hfvc


def test_controller_without_ground_truth(planner):
    """A robot that reports no object pose: the controller infers it from the hand (grasp kept)."""
    endpoint = free_loopback_endpoint()
    scene = load_scene("finger-slide")
    with (
        SimRobotServer(
            SharedGraspSim(scene), "blind", listen=(endpoint,), ground_truth=False, limits=LOCKSTEP
        ) as server,
        RobotBridgeClient("blind", endpoint, timeout=TIMEOUT_S) as client,
    ):
        state = client.wait_for_robot()
        assert state.object_pose is None and state.contacts is None and state.mode is None
        records = run_planner_controller(client, scene, planner, 5)
        assert [r.planned_mode for r in records] == ["llf"] * 5
        # ground truth from the simulator itself: the block slid with the finger
        assert server.sim.state().mode == "llf"
        server.sim.close()


def test_reset_duplicates_and_invalid_commands(robot):
    server, client = robot
    press = Hfvc.force(np.array([0.0, -15.0, 0.0]), L)
    s1 = client.execute(press, characteristic_length=L, duration_s=0.1)
    assert s1.time_s == pytest.approx(0.1) and s1.mode == "fff"
    assert s1.hand_wrench[1] == pytest.approx(-15.0, abs=0.5)
    # a re-sent command (same sequence) is not executed again: the robot re-publishes its state
    again = HfvcCommand.from_control(
        press, sequence=s1.command_sequence, stamp_ns=0, characteristic_length=L, duration_s=0.1
    )
    client.publish_raw(encode(again))
    # invalid commands are rejected and change nothing
    client.publish_raw(b'{"schema": "sharedgrasp.hfvc_command.v1", "sequence": 99}')
    client.publish_raw(b"not json")
    wrong_l = HfvcCommand.from_control(
        press, sequence=50, stamp_ns=0, characteristic_length=0.3, duration_s=0.1
    )
    client.publish_raw(encode(wrong_l))
    deadline = time.monotonic() + TIMEOUT_S
    while server.rejected < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.rejected == 3 and server.executed == 1
    assert client.state().time_s == pytest.approx(0.1)
    s2 = client.execute(press, characteristic_length=L, duration_s=0.02)
    assert s2.time_s == pytest.approx(0.12) and server.executed == 2
    fresh = client.reset(seed=4)
    assert fresh.time_s == 0.0 and fresh.command_sequence is None and fresh.mode == "sss"


def test_unreachable_robot_fails_fast():
    endpoint = free_loopback_endpoint()
    t0 = time.monotonic()
    with pytest.raises(BridgeError, match=endpoint.split("/")[1]):
        RobotBridgeClient("sim", endpoint, timeout=1.0)
    assert time.monotonic() - t0 < 5.0


def test_messages_validate_and_publish_their_schemas():
    cmd = HfvcCommand.from_control(
        Hfvc.velocity(np.array([0.1, 0.0, 0.0]), L),
        sequence=1,
        stamp_ns=5,
        characteristic_length=L,
        duration_s=0.02,
        mode="llf",
    )
    doc = json.loads(encode(cmd))
    jsonschema.validate(doc, json_schema(HfvcCommand))
    assert decode(encode(cmd), HfvcCommand) == cmd
    bad = dict(doc, omega_av=[0.1, 0.0])
    with pytest.raises(MessageError, match="omega_av"):
        decode(json.dumps(bad), HfvcCommand)
    with pytest.raises(MessageError, match="R_a"):
        decode(json.dumps(dict(doc, R_a=[[1, 0, 0], [0, 1, 0], [0, 1, 0]])), HfvcCommand)
    sim = SharedGraspSim(load_scene("cube-palm"))
    from sgenv.messages import robot_state_from_sim

    state = robot_state_from_sim("sim", 1, sim.state(), command_sequence=None, stamp_ns=0)
    jsonschema.validate(json.loads(encode(state)), json_schema(RobotState))
    sim.close()


def test_cli_bridge_serves_until_sigterm():
    endpoint = free_loopback_endpoint()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sgenv",
            "bridge",
            "finger-slide",
            "--name",
            "cli",
            "--listen",
            endpoint,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        deadline = time.monotonic() + 30.0
        client = None
        while client is None:
            try:
                client = RobotBridgeClient("cli", endpoint, timeout=TIMEOUT_S)
            except BridgeError:
                assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
                time.sleep(0.1)
        with client:
            state = client.wait_for_robot()
            assert state.name == "cli" and state.time_s == 0.0
            after = client.execute(
                Hfvc.force(np.array([0.0, -15.0, 0.0]), L), characteristic_length=L
            )
            assert after.time_s == pytest.approx(0.02)
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    bad = subprocess.run(
        [sys.executable, "-m", "sgenv", "bridge", "finger-slide", "--name", "a/b"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert bad.returncode == 2 and bad.stderr.strip().startswith("error: name:")


# ------------------------------------------------------------- limits and safe stops
# A hand "at rest": 1 mm/s, 2 % of the 0.05 m/s it moved at before the stop (the motors
# track a zero twist and correct the pose lag within ~10 ms, half a period).
SPEED_AT_REST = 1e-3
SLOW = 0.05  # m/s, a legal hand speed (a fifth of max_speed_xy)


def _serve(limits: RobotLimits, name: str = "sim", real_time_factor: float | None = None):
    endpoint = free_loopback_endpoint()
    server = SimRobotServer(
        SharedGraspSim(load_scene("finger-slide")),
        name,
        listen=(endpoint,),
        limits=limits,
        real_time_factor=real_time_factor,
    ).start()
    client = RobotBridgeClient(name, endpoint, timeout=TIMEOUT_S)
    client.wait_for_robot()
    return endpoint, server, client


def _close(server, *clients):
    for c in clients:
        c.close()
    server.close()
    server.sim.close()


def _speed(state) -> float:
    vx, vy, w = state.hand_twist
    return float(np.hypot(vx, vy) + abs(w) * L)


def test_50_m_s_is_refused_and_the_moving_hand_stops(robot):
    server, client = robot
    s1 = client.execute(
        Hfvc.velocity([SLOW, 0.0, 0.0], L), characteristic_length=L, duration_s=PERIOD
    )
    assert s1.hand_twist[0] == pytest.approx(SLOW, rel=0.02) and s1.safe_stop is None
    reference = server.sim.hand_reference.copy()
    with pytest.raises(
        CommandRefusedError, match=r"command\.velocity: vx = 50 m/s exceeds max_speed_xy 0\.25 m/s"
    ):
        client.execute(
            Hfvc.velocity([50.0, 0.0, 0.0], L), characteristic_length=L, duration_s=PERIOD
        )
    state = client.last_state
    assert state.command_sequence == s1.command_sequence + 1 and state.command_elapsed_s is None
    assert state.refused.startswith("command.velocity: vx = 50 m/s")
    assert state.safe_stop == f"command {s1.command_sequence + 1} refused"
    # never executed: the robot ran one safe-stop period instead (zero twist: the reference froze)
    assert state.time_s == pytest.approx(2 * PERIOD)
    np.testing.assert_array_equal(server.sim.hand_reference, reference)
    assert _speed(state) < SPEED_AT_REST
    assert state.hand_pose[0] - s1.hand_pose[0] < SLOW * PERIOD  # not the 1 m of 50 m/s for 20 ms
    assert server.executed == 1 and server.refused == 1 and server.safe_stops == 1


def test_1e6_newton_and_1e6_seconds_are_refused(robot):
    server, client = robot
    start = client.state()
    with pytest.raises(
        CommandRefusedError, match=r"command\.force: fy = -1e\+06 N exceeds max_force_xy 40 N"
    ):
        client.execute(Hfvc.force([0.0, -1e6, 0.0], L), characteristic_length=L)
    with pytest.raises(
        CommandRefusedError, match=r"command\.force: tau = 2 N m exceeds max_torque 1 N m"
    ):
        client.execute(Hfvc.force([0.0, 0.0, 2.0], L), characteristic_length=L)
    with pytest.raises(
        CommandRefusedError, match=r"command\.duration_s: 1e\+06 s exceeds max_duration_s 0\.5 s"
    ):
        client.execute(Hfvc.velocity([0.0, 0.0, 0.0], L), characteristic_length=L, duration_s=1e6)
    after = client.state()  # still answering
    # at rest all along: nothing was executed, not even a stop period
    assert (
        after.time_s == 0.0
        and after.hand_pose == start.hand_pose
        and after.hand_wrench == start.hand_wrench
    )
    assert server.executed == 0 and server.refused == 3 and server.safe_stops == 0
    # a re-sent refused command gets its refusal again, and a legal one runs
    ok = client.execute(Hfvc.force([0.0, -15.0, 0.0], L), characteristic_length=L)
    assert ok.refused is None and ok.safe_stop is None and ok.time_s == pytest.approx(PERIOD)


def test_state_queries_are_answered_while_a_long_command_runs():
    # The robot paced in real time, as a real one: the command lasts 0.5 s of wall time
    # (unpaced, the simulation ran it in ~30 ms, and on a loaded machine no query
    # round trip fitted in it). A query must not wait for the whole command.
    _, server, client = _serve(LOCKSTEP, "paced", real_time_factor=1.0)
    try:
        _long_command_with_queries(server, client)
    finally:
        _close(server, client)


def _long_command_with_queries(server, client):
    duration = LOCKSTEP.max_duration_s  # the longest legal command: 25 periods
    msg = HfvcCommand.from_control(
        Hfvc.velocity([SLOW, 0.0, 0.0], L),
        sequence=1,
        stamp_ns=0,
        characteristic_length=L,
        duration_s=duration,
    )
    x0 = client.state().hand_pose[0]
    t0 = time.monotonic()
    client.publish_raw(encode(msg))
    during, final = [], None
    deadline = time.monotonic() + TIMEOUT_S
    while final is None and time.monotonic() < deadline:
        s = client.state()  # raises BridgeError if the robot does not answer
        if s.command_sequence == 1:
            if s.command_elapsed_s >= duration:
                final = s
            else:
                during.append(s)
    assert final is not None
    # paced: the last slice began no sooner than one period before the command's end
    assert time.monotonic() - t0 >= duration - PERIOD
    assert len(during) >= 3, "state queries were not answered while the command ran"
    # the answers in between are those of the slices: whole control periods, increasing
    elapsed = [s.command_elapsed_s for s in during]
    assert elapsed == sorted(elapsed) and all(0 < e < duration for e in elapsed)
    for e in elapsed:
        assert e / PERIOD == pytest.approx(round(e / PERIOD), abs=1e-9)
    assert final.time_s == pytest.approx(duration)
    assert final.hand_pose[0] - x0 == pytest.approx(SLOW * duration, rel=0.02)  # 2.5 cm
    assert server.executed == 1


def test_a_paced_command_is_preempted_by_a_newer_one_while_it_waits():
    _, server, client = _serve(LOCKSTEP, "paced-preempt", real_time_factor=1.0)
    try:
        first = HfvcCommand.from_control(
            Hfvc.velocity([SLOW, 0.0, 0.0], L),
            sequence=1,
            stamp_ns=0,
            characteristic_length=L,
            duration_s=LOCKSTEP.max_duration_s,
        )
        client.publish_raw(encode(first))
        while client.state().command_sequence != 1:  # it runs (paced: 0.5 s of wall time)
            pass
        second = client.execute(
            Hfvc.velocity([0.0, 0.0, 0.0], L), characteristic_length=L, duration_s=PERIOD
        )
        assert second.command_sequence == 2 and server.preempted == 1
        assert second.time_s < LOCKSTEP.max_duration_s  # the first was cut short
    finally:
        _close(server, client)


@pytest.mark.parametrize("factor", [0.0, -1.0, math.inf, math.nan])
def test_a_bad_real_time_factor_is_refused(factor):
    with (
        SharedGraspSim(load_scene("finger-slide")) as sim,
        pytest.raises(ValueError, match="real_time_factor: must be a positive number"),
    ):
        SimRobotServer(sim, "bad", real_time_factor=factor)


def test_command_time_out_stops_the_robot():
    limits = RobotLimits()  # the default time-out, configs/limits.yaml
    endpoint, server, client = _serve(limits, "watchdog")
    observer = RobotBridgeClient("watchdog", endpoint, timeout=TIMEOUT_S)
    try:
        s1 = client.execute(
            Hfvc.velocity([SLOW, 0.0, 0.0], L), characteristic_length=L, duration_s=PERIOD
        )
        reference = server.sim.hand_reference.copy()
        assert s1.hand_twist[0] == pytest.approx(SLOW, rel=0.02)
        client.close()  # the operator is gone: no more commands
        deadline = time.monotonic() + TIMEOUT_S
        stopped = observer.state()
        while stopped.safe_stop is None and time.monotonic() < deadline:
            time.sleep(0.01)
            stopped = observer.state()
        assert (
            stopped.safe_stop
            == f"no command for {limits.command_timeout_s:g} s (command_timeout_s)"
        )
        assert stopped.refused is None and stopped.command_sequence == s1.command_sequence
        # one control period of zero twist: the reference did not move, the hand is at rest
        assert stopped.time_s == pytest.approx(2 * PERIOD)
        np.testing.assert_array_equal(server.sim.hand_reference, reference)
        assert _speed(stopped) < SPEED_AT_REST
        # at rest the robot waits without stopping again
        time.sleep(3 * limits.command_timeout_s)
        assert observer.state().time_s == pytest.approx(2 * PERIOD) and server.safe_stops == 1
        # a new command moves it again
        s2 = observer.execute(
            Hfvc.velocity([SLOW, 0.0, 0.0], L), characteristic_length=L, duration_s=PERIOD
        )
        assert s2.safe_stop is None and s2.time_s == pytest.approx(3 * PERIOD)
    finally:
        _close(server, client, observer)


def test_the_force_loop_is_clamped_to_the_speed_limit():
    """A legal force command whose admittance motion would be faster than max_speed_xy.

    Pressing 15 N from rest, the force loop starts at k_f * 15 N = 0.015 m/s; with
    max_speed_xy = 0.01 m/s every step's twist is scaled into it.
    """
    limits = RobotLimits(max_speed_xy=0.01, command_timeout_s=3600.0)
    _, server, client = _serve(limits, "clamp")
    try:
        y0 = server.sim.hand_reference[1]
        s = client.execute(
            Hfvc.force([0.0, -15.0, 0.0], L), characteristic_length=L, duration_s=0.1
        )
        assert server.clamped_steps > 0
        assert abs(server.sim.hand_reference[1] - y0) <= limits.max_speed_xy * 0.1 + 1e-12
        assert s.hand_wrench[1] == pytest.approx(-15.0, abs=0.5)  # slower, but still gets there
    finally:
        _close(server, client)
