from __future__ import annotations

from pathlib import Path

import pytest

from flexjoint_ros.errors import ParameterError
from flexjoint_ros.parameters import NODE_PARAMS, ControllerConfig, PlantConfig, load_params_file

CONFIG = Path(__file__).resolve().parent.parent / "config" / "flexjoint.yaml"


def test_the_shipped_yaml_names_every_parameter_with_its_default():
    loaded = load_params_file(CONFIG)
    assert set(loaded) == set(NODE_PARAMS)
    for node, specs in NODE_PARAMS.items():
        assert set(loaded[node]) == {s.name for s in specs}, node
        for s in specs:
            value = loaded[node][s.name]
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
