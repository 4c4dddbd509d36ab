"""The hardware runtime on the stand-in board (runtime/fakehil.py), on a virtual clock: the board's
calls, its watchdog, and every safety rule, asserted against the stand-in's record of what the
amplifier received."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexjoint_ros.core.model import QuanserParams, physical_matrices
from flexjoint_ros.core.plant import Disturbance, PlantSimulator
from flexjoint_ros.runtime.fakehil import HIL, HILError
from flexjoint_ros.runtime.hardware import HardwareRuntime, HardwareSettings

TS = 1e-3


class VirtualClock:
    """The board's time and the OS's sleep, both in the test's hands."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += max(dt, 0.0)


def fake_board(clock: VirtualClock, *, uncertainty: float = 0.4, disturbance: float = 2.0, x0=(0.0, 0.0, 0.0, 0.0)):
    A, B = physical_matrices(QuanserParams(), uncertainty)
    sim = PlantSimulator(
        A, B, sample_time=TS, substeps=10, voltage_limit=None, x0=x0,
        disturbance=Disturbance(disturbance, 1 / (2 * math.pi)),
    )  # fmt: skip
    return HIL(plant=sim, clock=clock, sleep=clock.sleep)


def opened(clock: VirtualClock, card_id: str = "0", **settings) -> tuple[HardwareRuntime, HIL]:
    card = fake_board(clock)
    rt = HardwareRuntime(
        card, HardwareSettings(card_id=card_id, **settings), clock=clock, sleep=clock.sleep, wall_ns=lambda: 0
    )
    rt.open()
    return rt, card


def volts_at(card: HIL, t: float) -> float:
    """The model's voltage at the amplifier at time t (the DAC's through the rig's -1)."""
    return card.wiring.motor * card.voltage_at(t)


# --------------------------------------------------------------------------- the stand-in itself


def test_the_stand_in_refuses_a_board_that_is_not_there_with_the_boards_kind_of_message():
    with pytest.raises(HILError) as exc:
        HIL().open("q8_usb", "0")
    assert "could not be found" in exc.value.get_error_message() and exc.value.error_code < 0
    with pytest.raises(HILError, match="could not be found"):
        HIL().open("fake", "7")


def test_the_stand_ins_task_blocks_to_its_sample_clock_fills_the_callers_buffer_and_overflows_when_not_read():
    clock = VirtualClock()
    card = fake_board(clock, disturbance=0.0)
    card.open("fake", "0")
    chans = np.array([0, 1], dtype=np.int32)
    task = card.task_create_encoder_reader(100, chans, 2)
    t0 = clock()
    card.task_start(task, 0, 1000.0, HIL.INFINITE)
    buf = np.full(6, -99, dtype=np.int32)
    assert card.task_read_encoder(task, 1, buf) == 1 and clock() == t0  # sample 0 exists at the start
    assert card.task_read_encoder(task, 3, buf) == 3
    assert clock() == pytest.approx(t0 + 3e-3)  # it slept to sample 3
    assert list(buf) == [0] * 6  # at rest: every count 0, in the caller's buffer, sample-major
    clock.t += 0.2  # 200 samples unread, the buffer holds 100
    with pytest.raises(HILError, match="overflowed"):
        card.task_read_encoder(task, 1, buf)


def test_the_stand_ins_dac_saturates_and_its_watchdog_expires_to_zero_and_refuses_io_until_cleared():
    clock = VirtualClock()
    card = fake_board(clock)
    card.open("fake", "0")
    ch = np.array([0], dtype=np.int32)
    card.write_analog(ch, 1, np.array([15.0]))
    assert card.writes[-1][2] == 10.0  # the DAC's range
    card.watchdog_set_analog_expiration_state(ch, 1, np.array([0.0]))
    card.watchdog_start(0.05)
    clock.t += 0.03
    assert card.watchdog_reload()
    clock.t += 0.06  # no reload for 60 ms
    assert not card.watchdog_reload() and card.watchdog_is_expired()
    assert card.voltage_at(clock.t) == 0.0 and card.writes[-1][0] == pytest.approx(clock.t - 0.01)  # at expiry
    with pytest.raises(HILError, match="watchdog has expired"):
        card.write_analog(ch, 1, np.array([1.0]))
    card.watchdog_clear()
    card.write_analog(ch, 1, np.array([1.0]))
    assert card.voltage_at(clock.t) == 1.0


# --------------------------------------------------------------------------- the runtime


def test_open_zeroes_the_encoders_at_rest_sets_the_watchdog_to_zero_volts_and_the_loop_starts_it_and_the_task():
    clock = VirtualClock()
    rt, card = opened(clock)
    rt.read()  # the watchdog and the task start with the loop, not with the open
    assert card.calls == [
        "open", "set_encoder_counts", "watchdog_set_analog_expiration_state", "task_create_encoder_reader",
        "task_start", "watchdog_start",
    ]  # fmt: skip
    assert card.writes[0][2] == 0.0  # 0 V before anything else
    assert card._wd_state == {0: 0.0}


def test_a_link_that_does_not_come_to_rest_is_refused_before_the_encoders_are_zeroed():
    clock = VirtualClock()
    card = fake_board(clock, disturbance=0.0, x0=(0.0, 0.3, 0.0, 0.0))  # a deflected, undamped arm rings on
    rt = HardwareRuntime(card, HardwareSettings(rest_timeout=1.0), clock=clock, sleep=clock.sleep, wall_ns=lambda: 0)
    with pytest.raises(RuntimeError, match="did not come to rest within 1 s"):
        rt.open()
    assert "watchdog_start" not in card.calls
    rt.close()
    assert card.calls[-1] == "close" and card.voltage_at(clock.t) == 0.0


def test_close_writes_zero_volts_then_stops_the_watchdog_and_the_task_and_closes_even_when_a_step_fails():
    clock = VirtualClock()
    rt, card = opened(clock)
    rt.read()
    rt.on_command(3.0, clock())
    assert volts_at(card, clock.t) == 3.0
    n = len(card.calls)
    assert rt.close() == []
    assert card.calls[n:] == ["watchdog_stop", "task_stop", "task_delete", "close"]
    assert card.voltage_at(clock.t) == 0.0
    # a board that is gone: every step is still tried, and each failure said
    rt2, card2 = opened(VirtualClock())
    card2.unplug()
    errors = rt2.close()
    assert [e.split(":")[0] for e in errors] == ["0 V", "watchdog_stop", "task_stop", "task_delete"]
    assert all("removed or disconnected" in e for e in errors) and card2.calls[-1] == "close"


def test_a_stale_command_gives_zero_volts_within_the_timeout_and_one_sample():
    clock = VirtualClock()
    rt, card = opened(clock, command_timeout=0.05)
    rt.read()
    rt.on_command(2.0, clock())
    last = clock()
    for _ in range(200):  # 0.2 s of samples, no command
        assert rt.read() is not None
    t_zero = next(t for t, c, v in card.writes if c == 0 and t > last and v == 0.0)
    assert t_zero - last <= 0.05 + TS + 1e-9
    assert rt.counters.timeouts == 1


def test_a_non_finite_command_gives_zero_volts_and_a_big_one_is_clipped_both_counted():
    clock = VirtualClock()
    rt, card = opened(clock, voltage_limit=6.0)
    rt.read()
    rt.on_command(3.0, clock())
    rt.on_command(float("nan"), clock())
    assert volts_at(card, clock.t) == 0.0 and rt.counters.refused_nonfinite == 1
    rt.on_command(-40.0, clock())
    assert volts_at(card, clock.t) == -6.0 and rt.counters.clipped == 1
    rt.on_command(float("inf"), clock())
    assert volts_at(card, clock.t) == 0.0 and rt.counters.refused_nonfinite == 2


def test_an_angle_past_its_limit_latches_zero_volts_within_a_sample_until_cleared_on_purpose():
    clock = VirtualClock()
    rt, card = opened(clock, theta_limit=math.radians(30.0), command_timeout=1.0)
    crossed = None
    for _ in range(3000):
        s = rt.read()
        assert s is not None
        if crossed is None and abs(card.plant.x[0]) > math.radians(30.0):
            crossed = clock()  # the true servo angle crosses the limit around here
        if rt.fault is not None:
            break  # the read that latched it: 0 V is at the amplifier already, before any command
        rt.on_command(4.0, clock())  # drives theta out (the model's +4 V) and keeps asking
    assert volts_at(card, clock.t) == 0.0
    assert rt.fault is not None and "theta" in rt.fault and "past its limit of 30.0 deg" in rt.fault
    assert crossed is not None and clock() - crossed <= TS + 1e-9  # within one sample of the crossing
    latched = clock()
    for _ in range(200):  # the controller goes on asking for 4 V: nothing reaches the amplifier
        rt.read()
        rt.on_command(4.0, clock())
    assert all(v == 0.0 for t, c, v in card.writes if c == 0 and t >= latched)
    ok, why = rt.clear_fault()  # still past the limit: refused
    assert not ok and "still past a limit" in why
    # bring the arm back "by hand": the plant's state, then good samples do not clear it ...
    card.plant.x = np.zeros(4)
    for _ in range(50):
        rt.read()
        rt.on_command(1.0, clock())
    assert rt.fault is not None and volts_at(card, clock.t) == 0.0
    ok, why = rt.clear_fault()  # ... only this does
    assert ok and why.startswith("cleared: theta")
    rt.read()
    rt.on_command(1.0, clock())
    assert volts_at(card, clock.t) == 1.0


def test_an_expired_board_watchdog_fails_the_loop_for_good_and_the_board_holds_zero_volts():
    clock = VirtualClock()
    rt, card = opened(clock, watchdog_timeout=0.1, command_timeout=1.0)
    rt.read()
    rt.on_command(2.5, clock())
    clock.t += 0.25  # the loop stalls for 250 ms: no reload
    assert rt.read() is None
    assert rt.failed is not None and "watchdog expired" in rt.failed
    assert volts_at(card, clock.t) == 0.0
    rt.on_command(2.0, clock())  # nothing more goes out, and the loop does not resume
    assert rt.read() is None and volts_at(card, clock.t) == 0.0


def test_a_lost_board_fails_the_loop_and_closing_still_tries_every_step():
    clock = VirtualClock()
    rt, card = opened(clock)
    rt.read()
    card.unplug()
    assert rt.read() is None and "removed or disconnected" in (rt.failed or "")
    assert len(rt.close()) == 4 and card.calls[-1] == "close"


def test_a_second_sender_is_held_at_zero_volts_while_the_node_judges_two():
    clock = VirtualClock()
    rt, card = opened(clock)
    rt.read()
    rt.exclusive_hold = True
    rt.on_command(5.0, clock())
    assert volts_at(card, clock.t) == 0.0 and rt.counters.held == 1
    rt.exclusive_hold = False
    rt.on_command(5.0, clock())
    assert volts_at(card, clock.t) == 5.0


@pytest.mark.slow
def test_the_closed_loop_through_the_board_tracks_the_square_wave_as_the_simulated_free_running_plant():
    # the shipped controller, free-running on the board's clock, 0.3 ms after each sample
    from flexjoint_ros.core.sampled import simulate_sampled
    from flexjoint_ros.nodes.build import controller_runtime
    from flexjoint_ros.parameters import ControllerConfig, PlantConfig, offline_scenario

    clock = VirtualClock()
    rt, card = opened(clock, command_timeout=0.05)
    c = controller_runtime(ControllerConfig.from_params({}))
    tips, models = [], []
    steps = 6000
    for _ in range(steps):
        s = rt.read()
        assert s is not None
        out = c.on_measurement(s.stamp_ns, ("servo", "arm"), list(s.positions), [], clock() * 0 + s.t + 3e-4)
        tips.append(float(card.plant.x[0] + card.plant.x[1]))
        if out is not None:
            clock.t += 3e-4  # the controller's answer comes 0.3 ms after the sample
            rt.on_command(out.u, clock())
            if out.internals:
                models.append(out.internals[13])
    ref = simulate_sampled(
        offline_scenario(PlantConfig.from_params({}), ControllerConfig.from_params({}), duration=6.0, delay_steps=1),
        record=True,
    )
    e_board = np.array(tips[1:]) - ref.trajectories["y_m"][: steps - 1]
    rms_board = float(np.sqrt(np.mean(e_board**2)))
    assert rms_board <= 1.2 * float(ref.rms_tracking_error), (rms_board, float(ref.rms_tracking_error))
    assert rt.counters.timeouts == 0 and rt.fault is None and rt.failed is None


def test_the_stand_in_idles_exactly_the_joint_at_rest_or_coasting_before_its_task_starts():
    # a long wait before the run is stepped at once (one power of the transition), to the same state
    # as sample by sample
    clock_a, clock_b = VirtualClock(), VirtualClock()
    a, b = fake_board(clock_a, x0=(0.0, 0.0, 0.3, 0.0)), fake_board(clock_b, x0=(0.0, 0.0, 0.3, 0.0))
    a.open("fake", "0")
    b.open("fake", "0")
    ch = np.array([0], dtype=np.int32)
    a.write_analog(ch, 1, np.array([1.0]))
    b.write_analog(ch, 1, np.array([1.0]))
    buf = np.zeros(2, dtype=np.int32)
    chans = np.array([0, 1], dtype=np.int32)
    for k in range(2000):  # b: in 1 ms reads (each steps one sample)
        clock_b.t = 100.0 + (k + 1) * 1e-3
        b.read_encoder(chans, 2, buf)
    clock_a.t = 100.002  # a: the write taken up in two samples, then one read after 2 s
    a.read_encoder(chans, 2, buf)
    clock_a.t = 102.0
    a.read_encoder(chans, 2, buf)
    assert a.plant.steps < 10  # (it went the idle way: one step of 1998 samples, the plant reset there)
    np.testing.assert_allclose(a.plant.x, b.plant.x, rtol=1e-9, atol=1e-9)
    assert abs(a.plant.x[0]) > 0.5  # it moved: coasting at 0.3 rad/s and driven by 1 V


# --------------------------------------------------------------------------- rig-check


@pytest.mark.parametrize(
    ("card_id", "signs", "wrong"),
    [
        ("0", (1, -1, -1), []),  # wired as Quanser's q_srv02_rotflex: the defaults
        ("1", (1, 1, -1), ["alpha_sign"]),  # its link encoder turned round
        ("2", (1, -1, 1), ["voltage_sign"]),  # its motor leads swapped
    ],
)
def test_rig_check_finds_the_stand_ins_signs_and_names_a_flipped_one(card_id, signs, wrong):
    from flexjoint_ros.app.rigcheck import format_check, rig_check
    from flexjoint_ros.parameters import HardwareConfig

    cfg = HardwareConfig.from_params({"card_type": "fake", "card_id": card_id})
    clock = VirtualClock()
    check = rig_check(cfg, time_base=(clock, clock.sleep))
    assert (check.theta_sign, check.alpha_sign, check.voltage_sign) == signs
    assert check.wrong == wrong and check.plausible_counts
    text = format_check(check, cfg)
    assert f"    alpha_sign: {signs[1]}\n    voltage_sign: {signs[2]}" in text
    for name in wrong:
        assert f"WRONG   {name}: the file has" in text
    # with the signs it found in the file, the same bench checks clean
    if wrong:
        fixed = HardwareConfig.from_params(
            {"card_type": "fake", "card_id": card_id, "alpha_sign": signs[1], "voltage_sign": signs[2]}
        )
        again = VirtualClock()
        assert rig_check(fixed, time_base=(again, again.sleep)).wrong == []


def test_rig_check_tells_an_8192_count_encoder_configured_as_4096():
    from flexjoint_ros.app.rigcheck import rig_check
    from flexjoint_ros.parameters import HardwareConfig

    # the stand-in counts 8192 a revolution (the high-resolution option); the file says 4096
    cfg = HardwareConfig.from_params({"card_type": "fake"})
    clock = VirtualClock()
    from flexjoint_ros.runtime import hardware

    real_open = hardware.open_board

    def open_8192(settings, **kw):
        rt = real_open(settings, **kw)
        rt.card.counts_per_rev = 8192
        return rt

    hardware_open = pytest.MonkeyPatch()
    import flexjoint_ros.app.rigcheck as rc

    hardware_open.setattr(rc, "open_board", open_8192)
    try:
        check = rig_check(cfg, time_base=(clock, clock.sleep))
    finally:
        hardware_open.undo()
    assert not check.plausible_counts and 1.6 < check.counts_per_rev_estimate / 4096 < 2.5
