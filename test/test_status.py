"""What each node says on /diagnostics: the level and the line for each state, and the key-value codec."""

from __future__ import annotations

import pytest

from flexjoint_ros.io.diagnostics import decode_values, encode_values, level_name
from flexjoint_ros.runtime.status import ERROR, OK, WARN, controller_status, plant_status, recorder_status


def test_counters_survive_the_key_value_round_trip():
    values = {"steps": 3000, "on_time_fraction": 0.9931, "done": True, "bag": "out/run/bag", "rejected": {"stale": 2}}
    pairs = encode_values(values)
    assert dict(pairs)["bag"] == "out/run/bag"  # a string is shown as it is, not quoted
    assert decode_values(pairs) == values


@pytest.mark.parametrize(("level", "name"), [(b"\x00", "OK"), (b"\x01", "WARN"), (2, "ERROR"), (3, "STALE")])
def test_levels_read_alike_from_rclpy_bytes_and_rosbags_ints(level, name):
    assert level_name(level) == name


@pytest.mark.parametrize(
    ("diag", "expect"),
    [
        ({"samples_published": 0}, (OK, "waiting for the start and the controller")),
        ({"samples_published": 10, "t": 1.23, "on_time_fraction": 1.0}, (OK, "running, t = 1.2 s")),
        ({"done": True, "t": 10.0, "samples_published": 1}, (OK, "duration reached at t = 10.000 s")),
        ({"on_time_fraction": 0.931, "samples_published": 5}, (WARN, "real time not held: 93.1 % of samples on time")),
        ({"watchdog_active": True}, (WARN, "no command for 0.05 s: watchdog holding 0 V")),
        ({"refused_nonfinite": 3}, (WARN, "refused 3 non-finite commands (0 V instead)")),
        (
            {"exclusive_hold": True, "command_sources": 2, "command_publishers": 3, "watchdog_active": True},
            (
                ERROR,
                "more commands than samples on motor_voltage: a second sender, or one flooding "
                "(3 publishers in the graph): holding 0 V until one command per sample remains",
            ),
        ),
        (
            {"exclusive_hold": True, "command_not_own_hold": True, "command_publishers": 2},
            (
                ERROR,
                "a command on motor_voltage that the loop's controller did not send: a second sender "
                "(2 publishers in the graph): holding 0 V until 0.25 s after its last",
            ),
        ),
    ],
    ids=["waiting", "running", "done", "late", "watchdog", "non-finite", "two masters over the watchdog", "not own"],
)
def test_the_plant_status_follows_its_state_worst_first(diag, expect):
    assert plant_status(diag, command_timeout=0.05) == expect


def test_the_controller_status_follows_its_state_worst_first():
    kw = {"stale": False, "new_rejections": 0, "last_reason": ""}
    assert controller_status({"steps": 0}, **kw) == (OK, "waiting for joint_states")
    assert controller_status({"steps": 12}, **kw) == (OK, "controlling, 12 steps")
    assert controller_status({"steps": 12}, **{**kw, "stale": True})[0] == WARN
    got = controller_status({"steps": 12}, **{**kw, "new_rejections": 4, "last_reason": "non-finite position"})
    assert got == (WARN, "ignored 4 measurements in the last second: non-finite position")
    two = {"steps": 12, "exclusive_hold": True, "measurement_sources": 2, "measurement_publishers": 2}
    assert controller_status(two, **{**kw, "stale": True}) == (
        ERROR,
        "two senders on joint_states (2 publishers in the graph): commanding 0 V until one remains",
    )


def test_the_recorder_status_follows_its_state_worst_first():
    assert recorder_status({"received": {"/a": 1, "/b": 2}, "bag": "x"}) == (OK, "recording 2 topics to x")
    assert recorder_status({"missing_topics": ["/x"], "up_s": 30.0}) == (WARN, "no publisher yet for ['/x']")
    # a recorder started before the loop waits for its publishers: healthy, not a warning
    assert recorder_status({"missing_topics": ["/x"], "up_s": 2.0}) == (OK, "waiting for the publishers of ['/x']")
    full = recorder_status({"failed": "No space left on device", "missing_topics": ["/x"]})
    assert full == (ERROR, "recording stopped: No space left on device")


def test_a_starved_controller_says_so_with_what_it_changed_until_when():
    from test_runtime import make_controller, make_plant

    from flexjoint_ros.core.command import Command
    from flexjoint_ros.runtime.inject import run_with_fault

    c = make_controller(reference="unit_dc", command=Command("square", 0.35, 10.0))
    run_with_fault(make_plant(), c, 1500, fault="starve", first=200, samples=30, period=60)
    level, line = controller_status(c.diagnostics(), stale=False, new_rejections=0, last_reason="")
    assert level == WARN and line.startswith("starved: measurements came late in a burst (")
    assert "2.0 x tau and 2.0 x k until none has come for 1.0 s" in line
