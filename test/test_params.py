from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from flexjoint_ros.errors import ConfigError, ParameterError
from flexjoint_ros.parameters import NODE_PARAMS, ControllerConfig, PlantConfig, load_params_file

CONFIG = Path(__file__).resolve().parent.parent / "config" / "flexjoint.yaml"


#: Where the shipped file chooses differently from a node started bare: the loop on
#: simulated time (a node alone, without a file, is free-running on the wall clock).
SHIPPED_CHOICES = {("plant", "lockstep"): True, ("controller", "lockstep"): True}


def test_the_shipped_yaml_names_every_parameter_with_its_default():
    loaded = load_params_file(CONFIG)
    assert set(loaded) == set(NODE_PARAMS)
    for node, specs in NODE_PARAMS.items():
        assert set(loaded[node]) == {s.name for s in specs}, node
        for s in specs:
            value = loaded[node][s.name]
            if (node, s.name) in SHIPPED_CHOICES:
                assert value == SHIPPED_CHOICES[node, s.name] != s.default, (node, s.name)
                continue
            if isinstance(s.default, float):
                assert value == pytest.approx(s.default, rel=1e-9), (node, s.name)
            else:
                assert value == s.default, (node, s.name)


def test_lockstep_refuses_best_effort_control_topics():
    with pytest.raises(ParameterError, match="lockstep needs qos_reliability 'reliable'"):
        ControllerConfig.from_params({"lockstep": True, "qos_reliability": "best_effort"})
    with pytest.raises(ParameterError, match="lockstep needs qos_reliability 'reliable'"):
        PlantConfig.from_params({"lockstep": True, "qos_reliability": "best_effort"})


def test_an_unknown_qos_is_refused_by_name():
    with pytest.raises(ParameterError, match=r"qos_reliability='fast' is not one of \['reliable', 'best_effort'\]"):
        PlantConfig.from_params({"qos_reliability": "fast"})


def test_a_command_timeout_shorter_than_a_sample_is_refused():
    with pytest.raises(ParameterError, match=r"command_timeout=0.0015 s is shorter than one sample \(0.002 s\)"):
        PlantConfig.from_params({"rate_hz": 500.0, "command_timeout": 0.0015})
    for whole_or_more in (0.002, 0.003):  # one sample, and one and a half: taken
        assert PlantConfig.from_params({"rate_hz": 500.0, "command_timeout": whole_or_more}).command_timeout > 0


def test_an_unknown_parameter_is_refused_by_name_with_the_closest_known_one_and_rclpys_own_are_left_alone():
    known = sorted(s.name for s in NODE_PARAMS["plant"])
    typo = re.escape(f"unknown parameter(s) ['voltage_limt'] (did you mean 'voltage_limit'?); known: {known}")
    with pytest.raises(ParameterError, match=rf"^{typo}$"):
        PlantConfig.from_params({"voltage_limt": 5.0})
    # two unknown: both named, the hint for the first; nothing near: no hint
    with pytest.raises(ParameterError, match=re.escape("['rate_hx', 'zzz'] (did you mean 'rate_hz'?); known:")):
        PlantConfig.from_params({"zzz": 1, "rate_hx": 5.0})
    with pytest.raises(ParameterError, match=re.escape("unknown parameter(s) ['zzz']; known: [")):
        PlantConfig.from_params({"zzz": 1})
    # what rclpy declares on every node, and its QoS overrides, belong to rclpy: taken and ignored
    own = {"use_sim_time": True, "qos_overrides./joint_states.publisher.depth": 5, "start_type_description_service": 1}
    assert PlantConfig.from_params({**own, "voltage_limit": 5.0}).voltage_limit == 5.0


@pytest.mark.parametrize("names", [["a"], ["a", "a"], ["a", " "], ["", "b"], ["a", "b", "c"]])
def test_joint_names_must_be_two_different_non_empty_names(names):
    with pytest.raises(
        ParameterError, match=re.escape(f"joint_names must be two different names [theta, alpha], got {names}")
    ):
        PlantConfig.from_params({"joint_names": names})
    assert list(PlantConfig.from_params({"joint_names": ["base", "tip"]}).joint_names) == ["base", "tip"]


def _timed_refusal(path, match):
    import time

    t0 = time.monotonic()
    with pytest.raises(ConfigError, match=match) as info:
        load_params_file(path)
    took = time.monotonic() - t0
    print(f"{path.name}: refused in {took * 1e3:.0f} ms")
    assert took < 5.0  # a bounded answer, not the unbounded expansion it was (killed at 30 s, 1.6 GB)
    return str(info.value)


def test_yaml_aliases_are_refused_so_a_billion_laughs_file_cannot_expand(tmp_path):
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 10)]
    body = "\n".join(lines) + "\nplant:\n  ros__parameters:\n    initial_state: *a9\n"
    path = tmp_path / "laughs.yaml"
    path.write_text(body)
    msg = _timed_refusal(path, r"laughs\.yaml: not valid YAML at line 2, column \d+: aliases \(\*a0\) are not allowed")
    assert len(msg) < 300


def test_a_huge_value_is_refused_with_a_short_message(tmp_path):
    path = tmp_path / "huge.yaml"
    path.write_text('controller:\n  ros__parameters:\n    command_shape: "' + "x" * 500_000 + '"\n')
    msg = _timed_refusal(path, r"command_shape='x+'\.\.\. \(500000 characters\) is not one of")
    assert len(msg) < 300


def test_a_params_file_over_the_size_limit_is_refused_before_parsing(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_text("plant:\n  ros__parameters:\n    initial_state: [" + "0.0, " * 400_000 + "0.0]\n")
    _timed_refusal(path, r"big\.yaml: \d+ bytes is too large for a parameters file \(at most 1048576\)")


GAINS_DOC = r"\(docs/explanation/safety.md#gains-that-are-safe\)$"  # the section that explains the ranges


@pytest.mark.parametrize(
    ("given", "message"),
    [
        ({"tau": 0.0005}, r"tau=0.0005 s is outside its range \[0.005, 100\] s at 1000 Hz: below 5 Ts"),
        ({"tau": -0.01}, r"tau=-0.01 s is outside its range \[0.005, 100\] s at 1000 Hz " + GAINS_DOC),
        ({"tau": 0.003, "rate_hz": 500.0}, r"tau=0.003 s is outside its range \[0.01, 100\] s at 500 Hz: below 5 Ts"),
        ({"k": 500.0}, r"k=500 1/s is outside its range \[1e-06, 100\] 1/s at 1000 Hz: above 0.1/Ts"),
        ({"k": -1.0}, r"k=-1 1/s is outside its range \[1e-06, 100\] 1/s at 1000 Hz " + GAINS_DOC),
    ],
    ids=["tau below 5 Ts", "tau negative", "tau at 500 Hz", "k above 0.1/Ts", "k negative"],
)
def test_k_and_tau_out_of_range_name_the_one_range_that_holds_at_this_rate(given, message):
    # one range in every message, the one `ros2 param describe` shows (not a rate-free bound)
    with pytest.raises(ParameterError, match=message):
        ControllerConfig.from_params(given)


@pytest.mark.parametrize("rate", [500.0, 1000.0, 2000.0])  # where the shipped filter and model can run
def test_k_and_tau_are_taken_at_the_edges_of_their_range_and_refused_just_past_them(rate):
    # the ranges written out (docs/explanation/safety.md#gains-that-are-safe): k in [1e-6, 0.1/Ts], tau in [5 Ts, 100 s]
    edges = {"k": (1e-6, 0.1 * rate), "tau": (5.0 / rate, 100.0)}
    base = {"rate_hz": rate, "k": min(5.0, 0.1 * rate), "tau": max(0.01, 5.0 / rate)}  # both in range
    for name, (lo, hi) in edges.items():
        for value in (lo, hi):
            cfg = ControllerConfig.from_params({**base, name: value})
            assert getattr(cfg, name) == value
        for value in (lo * (1 - 1e-6), hi * (1 + 1e-6)):
            with pytest.raises(ParameterError, match=rf"^{name}=\S+ (1/)?s is outside its range .* at {rate:g} Hz"):
                ControllerConfig.from_params({**base, name: value})
        for value in (math.nan, math.inf, -math.inf):
            with pytest.raises(ParameterError, match=rf"^{name} must be a finite number, got {value}"):
                ControllerConfig.from_params({**base, name: value})


def _ranged():
    from flexjoint_ros.parameters.schema import (
        CONTROLLER_PARAMS,
        HARDWARE_PARAMS,
        LIVE_PARAMS,
        PLANT_PARAMS,
        RECORDER_PARAMS,
    )

    nodes = {"plant": PLANT_PARAMS, "controller": CONTROLLER_PARAMS, "recorder": RECORDER_PARAMS}
    nodes |= {"live": LIVE_PARAMS, "hardware": HARDWARE_PARAMS}
    # k and tau: their range is the rate's (the test above)
    return [(node, s) for node, specs in nodes.items() for s in specs if s.range and s.name not in ("k", "tau")]


@pytest.mark.parametrize(("node", "spec"), _ranged(), ids=lambda x: getattr(x, "name", x))
def test_every_ranged_parameter_is_refused_just_outside_either_end_of_its_range(node, spec):
    from flexjoint_ros.parameters.configs import CONFIGS

    lo, hi = spec.range
    step = 1 if isinstance(spec.default, int) else 1e-6 * max(1.0, abs(hi), abs(lo))
    for value in (hi + step, lo - step):
        want = re.escape(f"is outside its range [{lo:.12g}, {hi:.12g}]")
        with pytest.raises(ParameterError, match=rf"^{spec.name}=\S+ {want}"):
            CONFIGS[node].from_params({spec.name: value})
