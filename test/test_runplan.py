"""``flexjoint run``'s plan, worked out without starting anything."""

from __future__ import annotations

import argparse

import pytest

from flexjoint_ros.app.cli import build_parser
from flexjoint_ros.app.runplan import plan_run
from flexjoint_ros.errors import ConfigError, ParameterError


def _args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(["run", *argv])


def test_the_default_plan_is_paced_lockstep_composed_and_records_the_loops_own_topics():
    plan = plan_run(_args())
    assert plan.lockstep and plan.plant.real_time_factor == 1.0 and plan.controller.lockstep
    assert plan.processes == {"bench": ("plant", "controller", "recorder")}  # one process, one executor
    assert plan.composed and plan.host("recorder") == "bench"
    assert plan.mode == "lockstep, paced at 1x real time"
    assert {"/joint_states", "/motor_voltage", "/plant/state", "/controller/internals"} <= set(plan.needed_topics)
    assert plan.params["plant"]["wait_for_subscribers"] == 2  # the controller and the recorder
    assert plan.expected_steps == 10_000


@pytest.mark.parametrize(
    ("argv", "mode", "processes"),
    [
        (("--rtf", "0"), "lockstep, as fast as it can", {"bench"}),
        (("--rtf", "0", "--recorder-apart"), "lockstep, as fast as it can", {"recorder", "loop"}),
        (("--free-running",), "free-running", {"bench"}),
        (("--free-running", "--recorder-apart"), "free-running", {"recorder", "loop"}),
        (("--free-running", "--separate"), "free-running", {"recorder", "plant", "controller"}),
        (("--rtf", "2", "--separate"), "lockstep, paced at 2x real time", {"recorder", "plant", "controller"}),
    ],
)
def test_one_switch_changes_the_mode_or_the_processes(argv, mode, processes):
    plan = plan_run(_args(*argv))
    assert plan.mode == mode and set(plan.processes) == processes


def test_a_namespace_resolves_every_topic_the_run_waits_for_and_the_nodes_names():
    plan = plan_run(_args("--namespace", "bench1"))
    assert plan.namespace == "/bench1" and plan.fqn("controller") == "/bench1/controller"
    assert "/bench1/joint_states" in plan.needed_topics and "/diagnostics" not in plan.needed_topics


def test_contradicting_or_bad_options_are_refused_before_anything_starts(tmp_path):
    with pytest.raises(ParameterError, match="--lockstep and --free-running exclude each other"):
        plan_run(_args("--lockstep", "--free-running"))
    with pytest.raises(ParameterError, match="--namespace"):
        plan_run(_args("--namespace", "bad name!"))
    f = tmp_path / "p.yaml"
    f.write_text("plant:\n  ros__parameters:\n    rate_hz: 500.0\n")
    with pytest.raises(ConfigError, match="plant rate_hz and controller rate_hz differ"):
        plan_run(_args("--params-file", str(f)))


def test_the_law_is_planned_for_the_controller_and_a_wrong_one_is_refused_by_argparse(capsys):
    plan = plan_run(_args("--law", "state_feedback"))
    assert plan.controller.law == "state_feedback"
    with pytest.raises(SystemExit):
        _args("--law", "pid")
    assert "invalid choice: 'pid'" in capsys.readouterr().err


def test_reference_poles_on_the_command_line_build_the_reference_model_and_exclude_a_preset():
    plan = plan_run(_args("--reference-poles", "15,0.7,25,35"))
    assert plan.params["controller"]["reference_model"] == "poles"
    assert plan.params["controller"]["reference_poles"] == [15.0, 0.7, 25.0, 35.0]
    assert plan.controller.reference.name == "poles"
    with pytest.raises(ParameterError, match="--reference-poles builds the reference model: it excludes --reference"):
        plan_run(_args("--reference-poles", "15,0.7,25,35", "--reference", "unit_dc"))
    with pytest.raises(SystemExit):  # argparse: not four numbers
        _args("--reference-poles", "15,0.7,25")
    with pytest.raises((ConfigError, ParameterError), match="faster than the loop can follow"):
        plan_run(_args("--reference-poles", "40,0.6,60,80"))


def test_the_launch_files_reference_arguments_become_the_controllers_parameters_checked_before_a_node_starts():
    from flexjoint_ros.app.launch import launch_overrides
    from flexjoint_ros.app.run import default_params_file

    def args(**given):
        return lambda name: given.get(name, "")

    _, over = launch_overrides(args(reference_poles="[15.0, 0.7, 25.0, 35.0]"), default_params_file())
    assert over["controller"] == {"reference_model": "poles", "reference_poles": [15.0, 0.7, 25.0, 35.0]}
    _, over = launch_overrides(args(reference="courseware"), default_params_file())
    assert over["controller"] == {"reference_model": "courseware"}
    with pytest.raises(ParameterError, match=r"reference_poles:='\[1, 2\]' must be four numbers"):
        launch_overrides(args(reference_poles="[1, 2]"), default_params_file())
    with pytest.raises(ConfigError, match=r"flexjoint.yaml: controller: reference_poles .*faster than the loop"):
        launch_overrides(args(reference_poles="40,0.6,60,80"), default_params_file())
    with pytest.raises(ConfigError, match=r"controller: reference_model='fast' is not one of"):
        launch_overrides(args(reference="fast"), default_params_file())


def test_hardware_puts_the_hardware_node_in_the_plants_seat_free_running_in_a_process_of_its_own():
    plan = plan_run(_args("--hardware", "fake", "--duration", "3"))
    assert plan.seat == "hardware" and not plan.lockstep
    assert plan.processes == {"recorder": ("recorder",), "hardware": ("hardware",), "controller": ("controller",)}
    assert plan.host("plant") == "hardware"  # whatever is in the plant's seat
    hw = plan.params["hardware"]
    assert (hw["card_type"], hw["duration"], hw["wait_for_start"]) == ("fake", 3.0, True)
    with pytest.raises(ParameterError, match=r"--hardware runs on the board's clock.*excludes --lockstep"):
        plan_run(_args("--hardware", "fake", "--lockstep"))


def test_the_launch_files_plant_hardware_argument_puts_the_board_in_the_plants_seat():
    from flexjoint_ros.app.launch import launch_overrides
    from flexjoint_ros.app.run import default_params_file

    def args(**given):
        return lambda name: given.get(name, "")

    _, over = launch_overrides(args(plant="hardware", card="fake"), default_params_file())
    assert over["hardware"] == {"card_type": "fake"} and over["controller"] == {"lockstep": False}
    _, over = launch_overrides(args(plant="hardware"), default_params_file())
    assert over["hardware"] == {"card_type": "q2_usb"}  # the file's board
    _, over = launch_overrides(args(), default_params_file())
    assert over["hardware"] == {}  # the simulated plant
    with pytest.raises(ParameterError, match=r"card:='fake' is the hardware node's board: give plant:=hardware"):
        launch_overrides(args(card="fake"), default_params_file())
    with pytest.raises(ParameterError, match=r"plant:=hardware runs on the board's clock: it excludes lockstep"):
        launch_overrides(args(plant="hardware", card="fake", lockstep="true"), default_params_file())
    with pytest.raises(ParameterError, match=r"plant:='real' must be sim"):
        launch_overrides(args(plant="real"), default_params_file())


def test_the_launch_files_overrides_reach_a_launch_ros_node_as_a_params_file_the_nodes_read():
    # launch_ros turns a dict's lists into tuples, which the nodes' safe loader refuses: a file instead
    from pathlib import Path

    from flexjoint_ros.app.launch import overrides_file
    from flexjoint_ros.parameters import load_params_file

    assert overrides_file({}) == []
    (path,) = overrides_file({"reference_model": "poles", "reference_poles": [15.0, 0.7, 25.0, 35.0], "k": 4.0})
    try:
        loaded = load_params_file(path)
    finally:
        Path(path).unlink()
    assert loaded["controller"] == {"reference_model": "poles", "reference_poles": [15.0, 0.7, 25.0, 35.0], "k": 4.0}
