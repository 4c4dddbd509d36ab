"""Rules that hold for every input, checked on inputs hypothesis draws (and shrinks, when one fails).

Each property is held to an independent answer: rclpy's own serializer, rcl's own params-file
rules (through rclpy), a clip written out here, or the whole range of runs drawn at once.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexjoint_ros.core.montecarlo import BLOCK
from flexjoint_ros.core.plant import PlantSimulator

# names as ROS carries them: any text without NUL (a C string each)
names_st = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=12)
floats_st = st.floats(allow_nan=True, allow_infinity=True, width=64)
stamps_st = st.tuples(st.integers(0, 2**31 - 1), st.integers(0, 10**9 - 1))


def _same(a, b) -> bool:
    """The same values, NaN where NaN was sent (numpy's own NaN-aware equality; shapes included)."""
    return np.array_equal(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64), equal_nan=True)


@settings(max_examples=300, deadline=None)
@given(
    names=st.lists(names_st, max_size=5),
    data=st.data(),
    stamp=stamps_st,
    frame=names_st,
    template=st.lists(names_st, min_size=1, max_size=3),
)
def test_any_joint_state_rclpy_writes_is_read_back_exactly(names, data, stamp, frame, template):
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    from flexjoint_ros.io.cdr import JointStateCodec

    n = len(names)
    position = data.draw(st.lists(floats_st, min_size=n, max_size=n))
    velocity = data.draw(st.one_of(st.just([]), st.lists(floats_st, min_size=n, max_size=n)))
    effort = data.draw(st.one_of(st.just([]), st.lists(floats_st, min_size=n, max_size=n)))
    sent = JointState(
        header=Header(stamp=Time(sec=stamp[0], nanosec=stamp[1]), frame_id=frame),
        name=names, position=position, velocity=velocity, effort=effort,
    )  # fmt: skip
    # a codec whose template is other names, or these names, with efforts or without: any path reads it the same
    for codec_names in (template, names or template):
        for with_effort in (False, True):
            codec = JointStateCodec(codec_names, effort=with_effort)
            got_stamp, got_names, pos, vel, eff = codec.decode(bytes(serialize_message(sent)))
            assert got_stamp == stamp[0] * 10**9 + stamp[1]
            assert list(got_names) == names
            assert _same(list(pos), position) and _same(list(vel), velocity) and _same(list(eff), effort)


@settings(max_examples=300, deadline=None)
@given(names=st.lists(names_st, min_size=1, max_size=5), data=st.data(), stamp=stamps_st)
def test_any_joint_state_built_here_is_what_rclpy_reads(names, data, stamp):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from flexjoint_ros.io.cdr import JointStateCodec

    position = data.draw(st.lists(floats_st, min_size=len(names), max_size=len(names)))
    msg = deserialize_message(JointStateCodec(names).encode(stamp[0] * 10**9 + stamp[1], position), JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (*stamp, "")
    assert list(msg.name) == names and _same(list(msg.position), position)
    assert list(msg.velocity) == [] and list(msg.effort) == []


# --------------------------------------------------------------------------- params files

token_st = st.from_regex(r"[a-z][a-z0-9_]{0,5}", fullmatch=True)


@st.composite
def key_and_node(draw):
    """A node key of any form rcl reads (names, ``*``, ``**``) and a namespace and node to address."""
    namespace = draw(st.lists(token_st, max_size=3))
    node = draw(token_st)
    parts = draw(st.lists(st.one_of(token_st, st.just("*"), st.just("**")), min_size=1, max_size=4))
    # often the node's own tokens, so that matches are as likely as misses
    if draw(st.booleans()):
        real = [*namespace, node]
        parts = [p if p in ("*", "**") else real[i] if i < len(real) else p for i, p in enumerate(parts)]
    return "/" + "/".join(parts), namespace, node


@pytest.mark.ros
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=key_and_node())
def test_any_node_key_addresses_the_nodes_rcl_gives_it_to(tmp_path_factory, case):
    import rclpy
    from rclpy.context import Context
    from rosutil import next_domain_id

    from flexjoint_ros.parameters.files import key_matches

    key, namespace, node = case
    path = tmp_path_factory.mktemp("keys") / "p.yaml"
    path.write_text(f'"{key}":\n  ros__parameters:\n    marker: 7\n')
    ns = "/" + "/".join(namespace)
    ctx = Context()
    rclpy.init(args=["--ros-args", "--params-file", str(path)], context=ctx, domain_id=next_domain_id())
    try:
        n = rclpy.create_node(node, namespace=ns, context=ctx, start_parameter_services=False)
        rcl_applies = "marker" in n._parameter_overrides  # rcl's own matching of the file's key
        n.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    fqn = ns.rstrip("/") + "/" + node
    assert key_matches(key, fqn) is rcl_applies, (key, fqn)


# --------------------------------------------------------------------------- the voltage limit


@settings(max_examples=200, deadline=None)
@given(
    limit=st.floats(0.1, 24.0),
    volts=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=50),
)
def test_the_plant_applies_any_command_clipped_to_its_limit_and_counts_each_clip(limit, volts):
    from flexjoint_ros.core.model import QuanserParams, physical_state_space

    A, B = physical_state_space(QuanserParams())
    sim = PlantSimulator(A, B, sample_time=1e-3, voltage_limit=limit, counts_per_rev=None)
    applied = [float(sim.step(v)) for v in volts]
    assert applied == [min(max(v, -limit), limit) for v in volts]  # the clip, written out
    assert sim.saturated == sum(abs(v) > limit for v in volts)


@settings(max_examples=200, deadline=None)
@given(
    limit=st.floats(0.5, 24.0),
    z=st.lists(st.floats(-50.0, 50.0), min_size=4, max_size=4),
    u_m=st.floats(-5.0, 5.0),
    steps=st.integers(1, 20),
)
def test_the_law_never_commands_past_its_limit_and_clips_only_what_it_must(limit, z, u_m, steps):
    from flexjoint_ros.core.controller import Gains, UdeSlidingModeController
    from flexjoint_ros.core.model import QuanserParams, phase_model, reference_preset

    law = UdeSlidingModeController(
        phase_model(QuanserParams()), reference_preset("paper"), Gains(5.0, 0.01, 1e-3), voltage_limit=limit
    )
    law.reset(np.asarray(z))
    for i in range(steps):
        out = law.step(np.asarray(z) * (1.0 + 0.01 * i), u_m)
        assert abs(out.u) <= limit
        assert out.u == min(max(out.u_unclipped, -limit), limit)


# --------------------------------------------------------------------------- seeded draws


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), start=st.integers(0, 3 * BLOCK - 1), data=st.data())
def test_a_runs_draws_depend_on_the_seed_and_its_index_only_for_any_range(seed, start, data):
    from flexjoint_ros.core.montecarlo import MonteCarloStudy

    stop = data.draw(st.integers(start + 1, 3 * BLOCK))
    spec = {
        "seed": seed,
        "parameters": {
            "Ks": {"dist": "uniform", "rel": 0.2},
            "Jarm": {"dist": "normal", "rel": 0.1},
            "delay_steps": {"dist": "integers", "low": 0, "high": 2},
            "Barm": {"dist": "uniform", "nominal": 0.004, "abs": 0.003},  # the later stream of its own
        },
    }
    st_ = MonteCarloStudy.from_spec(spec, runs=3 * BLOCK)
    whole, part = st_.draw(0, 3 * BLOCK), st_.draw(start, stop)
    for name in whole:
        assert np.array_equal(part[name], whole[name][start:stop]), name


@settings(max_examples=500, deadline=None)
@given(volts=st.floats(allow_nan=False, allow_infinity=False, width=64), stamp=st.integers(0, 2**63 - 1))
def test_a_tagged_command_is_the_same_command_within_2_to_the_minus_32_never_larger_and_says_its_sample(volts, stamp):
    import math
    import struct

    from flexjoint_ros.runtime.senders import TAG_BITS, command_tag, stamp_tag, tag_command

    tagged = tag_command(volts, stamp)
    assert math.copysign(1.0, tagged) == math.copysign(1.0, volts)  # the sign is kept
    low = struct.unpack("<Q", struct.pack("<d", tagged))[0] & ((1 << TAG_BITS) - 1)  # the bits, read here
    if abs(volts) >= 1e-300:  # any voltage: the tag is read back, the value barely moved
        assert abs(tagged) <= abs(volts) and abs(tagged - volts) <= abs(volts) * 2.0 ** (TAG_BITS - 52)
        assert command_tag(tagged) == low == stamp_tag(stamp) != 0
    elif volts == 0.0:  # 0 V stays exactly 0 V (what a script compares with), and carries no tag
        assert tagged == 0.0 and command_tag(tagged) is None
    else:  # as good as 0 V: it stays so to any amplifier
        assert abs(tagged) < 1e-299
