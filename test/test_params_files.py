"""Parameters files as rcl reads them: key forms, precedence, other nodes, ROS's own parameters,
typos, hostile files, and the file launch_ros writes for a Node's dict parameters."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from flexjoint_ros.errors import ConfigError
from flexjoint_ros.parameters import NODE_PARAMS, ControllerConfig, load_params_file
from flexjoint_ros.parameters.files import MAX_DEPTH, check_ros_args, key_matches, read_params_file, resolve

KEYS = """\
/**:
  ros__parameters:
    a: 1
    b: 1
/*:
  ros__parameters:
    c: 2
/**/controller:
  ros__parameters:
    b: 3
    d: 3
/lab/controller:
  ros__parameters:
    e: 4
    a: 4
controller:
  ros__parameters:
    f: 5
lab:
  controller:
    ros__parameters:
      g: 6
      nest:
        x: 7
/lab/*:
  ros__parameters:
    h: 8
camera:
  ros__parameters:
    exposure: 9
"""


@pytest.mark.parametrize(
    ("key", "fqn", "matches"),
    [
        ("/**", "/controller", True),
        ("/**", "/a/b/controller", True),
        ("/*", "/controller", True),
        ("/*", "/lab/controller", False),
        ("/**/controller", "/lab/controller", True),
        ("/**/controller", "/controller", True),
        ("/**/controller", "/lab/controllers", False),
        ("/lab/controller", "/controller", False),
        ("/controller", "/controller", True),
        ("/lab/*", "/lab/plant", True),
        ("/lab/*", "/lab/x/plant", False),
    ],
)
def test_a_node_key_matches_as_rcl_matches_it(key, fqn, matches):
    assert key_matches(key, fqn) is matches


def _rclpy_overrides(path, namespace: str) -> dict:
    """What rclpy itself applies to a node named controller in ``namespace`` (the oracle)."""
    import rclpy
    from rclpy.context import Context
    from rosutil import next_domain_id

    ctx = Context()
    args = ["--ros-args", "--params-file", str(path), "-r", f"__ns:={namespace}"]
    rclpy.init(args=args, context=ctx, domain_id=next_domain_id())
    try:
        node = rclpy.create_node("controller", context=ctx, start_parameter_services=False)
        got = {name: p.value for name, p in node._parameter_overrides.items()}
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return got


@pytest.mark.ros
@pytest.mark.parametrize("namespace", ["/", "/lab"])
def test_every_key_form_resolves_as_rclpy_resolves_it(tmp_path, namespace):
    path = tmp_path / "lab.yaml"
    path.write_text(KEYS)
    fqn = ("/lab" if namespace == "/lab" else "") + "/controller"
    ours = {name: value for name, (value, _) in resolve(read_params_file(path), fqn).items()}
    assert ours == _rclpy_overrides(path, namespace)
    assert "exposure" not in ours  # another node's entry is left alone


def test_a_later_entry_wins_over_an_earlier_one_whatever_its_form(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("controller:\n  ros__parameters:\n    k: 2.0\n/**:\n  ros__parameters:\n    k: 3.0\n")
    assert load_params_file(path)["controller"]["k"] == 3.0


def test_a_file_as_launch_ros_writes_dict_parameters_starts_both_composed_nodes(tmp_path):
    """launch_ros writes a Node's dict ``parameters`` into a ``/**`` file (the launch failure's root
    cause): the controller takes k, the plant leaves it alone, and nothing is refused."""
    shipped = tmp_path / "shipped.yaml"
    shipped.write_text("controller:\n  ros__parameters:\n    k: 2.0\n")
    launch = tmp_path / "launch_params_x.yaml"
    launch.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"k": 4.0, "lockstep": True}}}))
    argv = ["loop", "--ros-args", "--params-file", str(shipped), "--params-file", str(launch)]
    check_ros_args(argv, ["plant", "controller"])  # no ConfigError
    assert load_params_file(launch)["controller"] == {"k": 4.0, "lockstep": True}
    assert load_params_file(launch)["plant"] == {"lockstep": True}


def test_a_use_sim_time_for_every_node_beside_a_controller_entry_is_taken(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("/**:\n  ros__parameters:\n    use_sim_time: false\ncontroller:\n  ros__parameters:\n    k: 2.0\n")
    assert load_params_file(path)["controller"] == {"use_sim_time": False, "k": 2.0}


def test_a_whole_labs_file_leaves_other_nodes_alone_even_with_names_like_ours(tmp_path):
    """One file for a lab: another robot's ``arm_controller`` and a ``controller_manager`` are
    other nodes' entries, not typos of ``controller`` (found with the real ros2 run)."""
    path = tmp_path / "lab.yaml"
    path.write_text(
        "/lab/controller:\n  ros__parameters:\n    k: 3.0\n"
        "/other_robot/arm_controller:\n  ros__parameters:\n    gain: 1\n"
        "controller_manager:\n  ros__parameters:\n    update_rate: 100\n"
        "/**:\n  ros__parameters:\n    use_sim_time: false\n"
    )
    check_ros_args(["controller", "--ros-args", "-r", "__ns:=/lab", "--params-file", str(path)], ["controller"])
    assert load_params_file(path, namespace="/lab")["controller"] == {"k": 3.0, "use_sim_time": False}


def test_a_namespaced_entry_applies_in_its_namespace_only(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("/lab/controller:\n  ros__parameters:\n    k: 2.0\n")
    assert load_params_file(path, namespace="/lab")["controller"]["k"] == 2.0
    assert "controller" not in load_params_file(path)


def test_a_dump_of_the_nodes_own_parameters_reads_back_into_the_same_configuration(tmp_path):
    """As ``ros2 param dump /controller`` writes it: every declared parameter and rclpy's own."""
    values = {s.name: s.default for s in NODE_PARAMS["controller"]} | {"k": 2.5, "tau": 0.02}
    dump = {"/controller": {"ros__parameters": {**values, "use_sim_time": False,
                                                "start_type_description_service": True}}}  # fmt: skip
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(dump))
    loaded = load_params_file(path)["controller"]
    assert ControllerConfig.from_params(loaded) == ControllerConfig.from_params(values)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("controller:\n  ros__parameters:\n    tua: 0.01\n", r"unknown parameter 'tua' \(did you mean 'tau'\?\)"),
        ("/**:\n  ros__parameters:\n    tua: 0.01\n", r"unknown parameter 'tua' \(did you mean 'tau'\?\)"),
        ("plant:\n  ros__parameters:\n    k: 2.0\n", r"plant: unknown parameter 'k' \(a parameter of the controller\)"),
        ("controler:\n  ros__parameters:\n    k: 2.0\n", r"unknown node 'controler' \(did you mean 'controller'\?\)"),
    ],
)
def test_a_typo_in_this_packages_parameters_or_nodes_is_refused_naming_the_closest(tmp_path, text, match):
    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_params_file(path)


def test_somebody_elses_parameters_in_a_lab_wide_file_are_left_alone(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(
        "/**:\n  ros__parameters:\n    robot_description: urdf\ncamera:\n  ros__parameters:\n    exposure: 1\n"
    )
    assert load_params_file(path) == {"plant": {}, "controller": {}, "recorder": {}, "live": {}, "hardware": {}}


def test_a_minus_p_override_unknown_to_every_node_of_the_process_is_refused():
    with pytest.raises(ConfigError, match=r"-p kk:=...: unknown parameter 'kk' \(did you mean 'k'\?\)"):
        check_ros_args(["loop", "--ros-args", "-p", "kk:=5.0"], ["plant", "controller"])
    check_ros_args(["loop", "--ros-args", "-p", "k:=5.0"], ["plant", "controller"])  # the controller's


@pytest.mark.parametrize("depth", [MAX_DEPTH + 1, 100_000])
def test_deeply_nested_files_are_refused_in_one_line(tmp_path, depth):
    path = tmp_path / "deep.yaml"
    path.write_text("controller:\n  ros__parameters:\n    k: " + "[" * depth + "]" * depth + "\n")
    with pytest.raises(ConfigError, match=rf"deep\.yaml: not valid YAML at line \d+.*nesting deeper than {MAX_DEPTH}"):
        load_params_file(path)


@pytest.mark.ros
def test_a_node_given_a_deeply_nested_file_exits_2_in_one_line_and_so_does_flexjoint_run(tmp_path):
    from flexjoint_ros.app.launch import node_command

    path = tmp_path / "deep.yaml"
    path.write_text("controller:\n  ros__parameters:\n    k: " + "[" * 100_000 + "]" * 100_000 + "\n")
    node = subprocess.run(node_command("controller", params_file=path), capture_output=True, text=True, timeout=60)
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "flexjoint_ros.app.cli",
            "run",
            "--params-file",
            str(path),
            "--out",
            str(tmp_path / "r"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    for proc in (node, run):
        assert proc.returncode == 2, proc.stderr
        assert "nesting deeper than" in proc.stderr and "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
