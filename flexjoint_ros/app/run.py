"""``flexjoint run``: the loop and its recorder, end to end, as a short supervisor of named steps.

1. **plan** (:func:`flexjoint_ros.app.runplan.plan_run`, pure): the configs, the processes, the mode;
2. **start**: every process at once (the plant, the controller and the recorder composed in one;
   ``--recorder-apart``, ``--separate``),
   each discovered and matched before the plant may step;
3. **supervise**: until the plant has stepped its duration; a process that dies, a recording that
   fails or (lockstep) a controller missing for ``--stall-timeout`` ends the run with one line;
4. **report**: the bag read back, the summary, the figures.

The run directory holds ``params.yaml`` (what the nodes were started with),
``logs/<process>.log``, the bag ``bag/``, the figures ``figures/`` and ``summary.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import gc
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flexjoint_ros.app import outdir
from flexjoint_ros.app.runplan import RunPlan, default_params_file, plan_run
from flexjoint_ros.app.supervise import DIAGNOSTICS, Monitor, Processes
from flexjoint_ros.core.command import COMMAND_SHAPES
from flexjoint_ros.core.sampled import LAWS
from flexjoint_ros.errors import ParameterError, RunError
from flexjoint_ros.runtime.status import plant_waiting_line

if TYPE_CHECKING:
    from flexjoint_ros.app.figures import FigureWorkers

__all__ = ["RunError", "add_run_parser", "default_params_file", "final_counters", "run", "verify_done"]

#: What a run writes into its directory (what --force replaces).
RUN_OWNED = ("bag", "figures", "logs", "params.yaml", "summary.json")
#: What the plant logs when it has stepped its duration (nodes/plant_node.py).
DONE_MARKER = "]: duration reached: "
#: Below this fraction of samples on time a free-running run says that real time was not held.
ON_TIME_REQUIRED = 0.99
#: The final line each node logs, with its counters as JSON.
FINAL_MARKERS = {
    "plant": "plant stopped: ",
    "hardware": "hardware stopped: ",
    "controller": "controller stopped: ",
    "recorder": "recorder stopped: ",
    "live": "live stopped: ",
}
#: What the recorder logs when a write fails (nodes/recorder_node.py), followed by the reason.
RECORDING_STOPPED = "[recorder]: recording stopped: "
#: Free-running: the machine's own floor (a sleeping loop) is measured this long before the nodes start.
FLOOR_S = 1.0
#: the Foxglove layout of the live view (and of a recorded bag), in the package's share/ and the source tree
LAYOUT = "config/foxglove/flexjoint_layout.json"


#: Fast DDS's participant announcements at start: 100 at 50 ms (5 s) instead of its default 5 at
#: 100 ms. Processes that start together sometimes miss each other's burst, and then see each
#: other only at the next periodic announcement, 3 s later. A 1 s burst (20) was too short where a
#: node process takes 1.4 s to import: `benchmarks/bench_startup.py` measured 3 of 10 composed runs
#: and 4 of 5 separate ones over 3 s with 20, none with 100 (nodes up in 1.0-1.6 s and 2.0-2.6 s).
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- flexjoint run: more initial discovery announcements, so that processes started together find
     each other at once (app/run.py FASTDDS_PROFILE); the user's own profile file takes precedence. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="flexjoint_run" is_default_profile="true">
    <rtps><builtin><discovery_config>
      <initialAnnouncements><count>100</count><period><nanosec>50000000</nanosec></period></initialAnnouncements>
    </discovery_config></builtin></rtps>
  </participant>
</profiles>
"""
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def _isolated_env(logs: Path | None = None) -> tuple[dict[str, str], list[str]]:
    """The environment for the nodes: localhost discovery and a domain of the run's own,
    unless the user's environment chose them; with ``logs``, Fast DDS's profile for a quick
    start (written there), unless the user has a profile of their own or another middleware."""
    env = dict(os.environ)
    notes = []
    fastdds = env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") == "rmw_fastrtps_cpp"
    if logs is not None and fastdds and not any(v in env for v in PROFILE_VARS):
        profile = logs / "fastdds_profile.xml"
        profile.write_text(FASTDDS_PROFILE)
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile.resolve())
    if "ROS_AUTOMATIC_DISCOVERY_RANGE" not in env and "ROS_LOCALHOST_ONLY" not in env:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        notes.append("discovery on this host only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)")
    if "ROS_DOMAIN_ID" not in env:
        env["ROS_DOMAIN_ID"] = str(100 + os.getpid() % 100)
        notes.append(f"domain {env['ROS_DOMAIN_ID']} of this run's own (ROS_DOMAIN_ID)")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env, notes


def _write_params(path: Path, params: dict[str, dict[str, Any]], namespace: str) -> None:
    import yaml

    from flexjoint_ros.parameters.files import join_name

    doc = {join_name(namespace, node): {"ros__parameters": values} for node, values in params.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))


def _ros_args(plan: RunPlan) -> list[str]:
    """The namespace, and /clock into it: two lockstep benches on one domain keep their own time."""
    if plan.namespace == "/":
        return []
    return ["-r", f"__ns:={plan.namespace}", "-r", "/clock:=clock"]


@dataclass
class _Run:
    """What the steps share: the plan, the directory, the processes and the monitor."""

    plan: RunPlan
    out: Path
    procs: Processes
    monitor: Monitor
    say: Callable[..., None]
    running: bool = False
    #: wall seconds from the start of the processes to the plant's start
    nodes_up_s: float | None = None
    #: when the loop ended (time.monotonic()): the report says how long the user waited after it
    loop_end: float = 0.0

    @property
    def logs(self) -> Path:
        return self.out / "logs"

    @property
    def bag(self) -> Path:
        return self.out / "bag"

    def log_of(self, node: str) -> Path:
        return self.logs / f"{self.plan.host(node)}.log"

    def check(self) -> None:
        """A process that ended, or a recording that failed, ends the run with what it said."""
        proc = self.procs.dead()
        hosts_recorder = proc is not None and proc == self.plan.host("recorder")
        if hosts_recorder and self.running and (why := _recording_failure(self, self.monitor.diag)):
            raise RunError(why)
        if proc is not None:
            what = "exited during start-up" if not self.running else "died during the run"
            raise self.procs.failure(proc, what, self.plan.processes.get(proc, ()))


def _node_failure(r: _Run, node: str, what: str) -> RunError:
    """``node`` failed to come up: named in its process (composed: ``bench (recorder) ...``)."""
    host = r.plan.host(node)
    return r.procs.failure(host, what if host == node else f"({node}) {what}")


def _start(r: _Run, timeout: float) -> None:
    """Every process at once (each takes a second to import and join DDS); the plant holds
    until plant/start, sent once the recorder reads every topic: the bag misses nothing."""
    plan, monitor = r.plan, r.monitor
    for proc in plan.processes:
        r.procs.start(proc)
    if not monitor.spin_until(lambda: "recorder" in monitor.ready, timeout, r.check):
        raise _node_failure(r, "recorder", f"was not discovered within {timeout:g} s")
    for node, topic in (("plant", "joint_states"), ("controller", "motor_voltage")):
        if not monitor.spin_until(functools.partial(monitor.has_publisher, plan.fqn(topic)), timeout, r.check):
            raise _node_failure(r, node, f"was not discovered within {timeout:g} s")

    def matched() -> bool:
        """The recorder reads every topic, and the writers see it (no first batch lost)."""
        m = monitor.ready.get("recorder", {}).get("matched_publishers") or {}
        recorder = all(m.get(t, 0) >= 1 for t in plan.needed_topics)
        writers = (monitor.ready.get("plant", {}).get("state_readers", 0) >= 1) and (
            monitor.ready.get("controller", {}).get("internals_readers", 0) >= 1
        )
        return recorder and writers

    if not monitor.spin_until(matched, timeout, r.check):
        raise _node_failure(r, "recorder", f"did not match {plan.needed_topics} within {timeout:g} s")
    if plan.live and not monitor.spin_until(lambda: "live" in monitor.ready, timeout, r.check):
        raise r.procs.failure("live", f"was not discovered within {timeout:g} s")
    monitor.start_plant()


def _supervise(r: _Run, *, quiet: bool, stall_timeout: float) -> None:
    """Until the plant has stepped its duration: progress, and every way the run can fail."""
    plan, monitor = r.plan, r.monitor
    bar = None
    if not quiet:
        from tqdm import tqdm

        bar = tqdm(
            total=plan.duration,
            unit="s",
            mininterval=0.5,
            bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} s simulated [{elapsed}]",
        )
    budget = plan.budget_s()

    def progress() -> None:
        r.check()
        d = monitor.diag
        if plan.lockstep and float(d.get("waiting_s") or 0.0) > stall_timeout:
            raise RunError(f"{plant_waiting_line(d)}; gave up after --stall-timeout {stall_timeout:g} s")
        if bar is not None and d:
            t = min(float(d.get("t", 0.0)), plan.duration)
            if t > bar.n:
                bar.update(t - bar.n)

    # "Done" is what the run's own plant process writes to its log, which no peer can
    # forge; /diagnostics only moves the progress bar.
    try:
        done = monitor.spin_until(lambda: _plant_done(r.log_of("plant")), budget, progress)
    finally:
        if bar is not None:
            bar.update(max(0.0, min(float(monitor.diag.get("t", 0.0)), plan.duration) - bar.n))
            bar.close()
    if not done:
        forged = (
            f"; {DIAGNOSTICS} also had other publishers ({sorted(monitor.foreign)}), so the run could not "
            "trust its progress and ignored it"
            if monitor.foreign
            else ""
        )
        raise RunError(
            f"the plant did not reach {plan.duration:g} s of simulated time within {budget:g} s "
            f"(at {monitor.diag.get('t', 0.0):.2f} s){forged}; see {r.logs}"
        )


def _stop(r: _Run) -> None:
    """Every process stopped, the recorder's last; back as soon as the recorder's last log line
    says its bag is closed. Its process may still be exiting then (rclpy's teardown, 0.1-0.2 s):
    the report reads the bag meanwhile, and ``r.procs.close()`` waits for the exit after it."""
    recording = r.plan.host("recorder")  # its own process, or the bench with the loop in it
    r.procs.stop(tuple(p for p in r.plan.processes if p != recording))
    # The recorder takes what is queued for it before it closes the bag.
    log = r.log_of("recorder")
    r.procs.stop((recording,), grace=60.0, until=lambda: _has_final_line(log, FINAL_MARKERS["recorder"]))
    r.monitor.close()


def _failed(r: _Run, failure: RunError) -> RunError:
    """The failure, with what is on disk of the bag."""
    if "flexjoint recover" in str(failure):
        return failure  # it says what is on disk already
    if (r.bag / "metadata.yaml").exists():
        return RunError(f"{failure}\n  the bag recorded so far is closed and kept: {r.bag}")
    if r.bag.exists():
        return RunError(
            f"{failure}\n  the bag is incomplete (no metadata.yaml); its flushed chunks are kept: "
            f"rebuild it with `flexjoint recover {r.bag}`"
        )
    return failure


def run(args: argparse.Namespace) -> int:
    plan = plan_run(args)  # every value checked before anything starts
    if args.out is not None:
        outdir.check(args.out, RUN_OWNED, force=args.force, command="run")
    floor = None
    if not plan.lockstep:
        from flexjoint_ros.runtime.floor import sleep_floor

        floor = sleep_floor(FLOOR_S, plan.plant.sample_time)  # the machine's own, before the nodes load it
    # Only once everything checked out; a default directory is a fresh one, never shared.
    if args.out is not None:
        out = outdir.claim(args.out, RUN_OWNED, force=args.force, command="run")
    else:
        out = outdir.fresh(Path("out"), "run")
    plan.params["recorder"]["output"] = str((out / "bag").resolve())
    (out / "logs").mkdir(exist_ok=True)
    run_params = out / "params.yaml"
    _write_params(run_params, plan.params, plan.namespace)
    env, notes = _isolated_env(out / "logs")

    def say(*a: object) -> None:
        if not args.quiet:
            print(*a, flush=True)

    c = plan.controller
    period = f", period {c.command_period:g} s" if c.command_shape != "step" else ""
    if plan.seat == "hardware":
        where = f"the hardware node on {plan.params['hardware']['card_type']}, the controller and the recorder apart"
    elif plan.host("recorder") == plan.host("plant"):
        where = "plant, controller and recorder in one process"
    else:
        where = "plant and controller in one process" if plan.composed else "plant and controller as two processes"
    ns = f", namespace {plan.namespace}" if plan.namespace != "/" else ""
    say(
        f"flexjoint run: {args.duration:g} s, {plan.mode} ({where}{ns}), law {c.law}, k={c.k:g} 1/s, tau={c.tau:g} s, "
        f"reference {c.reference_model}, u_m {c.command_shape} {c.command_amplitude:g}{period}; " + "; ".join(notes)
    )
    say(f"  parameters: {plan.params_file} -> {run_params}")
    own = {plan.fqn(n) for nodes in plan.processes.values() for n in nodes}  # the nodes this run starts
    r = _Run(
        plan, out, Processes(out / "logs", env, run_params, _ros_args(plan)), Monitor(env, own, plan.namespace), say
    )
    started = time.monotonic()
    failure: RunError | None = None
    monitor_cpu = 0.0
    workers: FigureWorkers | None = None
    try:
        _start(r, args.startup_timeout)
        wall0 = time.monotonic()  # the plant is started: the loop's wall time counts from here
        r.nodes_up_s = wall0 - started
        say(f"  nodes up after {r.nodes_up_s:.1f} s; running")
        # The figures' processes start with the loop, at the lowest priority, and import matplotlib
        # while it runs: after it, the figures take the slowest one's drawing. Not beside a
        # wall-clock loop, whose timing would count their start-up as the machine's load.
        if plan.lockstep and not args.no_plots:
            from flexjoint_ros.app.figures import FigureWorkers

            try:
                workers = FigureWorkers()
            except OSError as exc:  # no processes to spare: the figures are drawn here, after the loop
                say(f"  figures: drawn after the loop ({exc})")
        if plan.lockstep:
            from flexjoint_ros.io.cdr import typestore

            typestore()  # rosbags' type store, which the report reads the bag with: 0.1-0.25 s to build
        if plan.live:
            say(f"  live view: {r.monitor.ready['live'].get('url')} (Foxglove: Open connection; layout {LAYOUT})")
        monitor_cpu0 = _own_cpu()  # the monitor's own, without the workers' start and the type store
        r.running = True
        _supervise(r, quiet=args.quiet, stall_timeout=args.stall_timeout)
        r.loop_end = time.monotonic()
        r.running = False
        monitor_cpu = _own_cpu() - monitor_cpu0
        wall = time.monotonic() - wall0
    except RunError as exc:
        failure = exc
    except KeyboardInterrupt:
        failure = RunError("interrupted; the bag recorded so far is kept")
    finally:
        _stop(r)
        if failure is not None and workers is not None:
            workers.close()
    try:
        if failure is not None:
            raise _failed(r, failure)
        with workers if workers is not None else contextlib.nullcontext(), _collector_off():
            return _report(r, args, monitor_cpu, wall, floor, workers)
    finally:
        r.procs.close()  # the processes' exit, which _stop left to finish while the report ran


@contextlib.contextmanager
def _collector_off() -> Iterator[None]:
    """The report with the garbage collector out of its way. What this process loaded (rclpy,
    scipy, rosbags' types: some 67 000 objects) stays for its life, frozen; the bag's messages, a
    memoryview each (100 000 in a 20 s run), live until the report is written and hold no cycles:
    the collector's passes, which they would set off, would find nothing
    (benchmarks/bench_report.py times the bag and the summary as they are, frozen and off)."""
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def _recording_failure(r: _Run, plant: dict[str, Any]) -> str | None:
    """What to say when the recorder stopped on a write error (a full disk), or None."""
    from flexjoint_ros.io.bag import messages_on_disk

    bag = r.bag
    rec = final_counters(r.logs).get("recorder") or {}
    # The recorder's last line may be cut short: its log is on the disk that filled (--out) and,
    # composed, shares it with the loop's lines. The error line it wrote when the write failed is
    # earlier and short.
    failed = rec.get("failed") or _after_last(_log_lines(r.log_of("recorder")), RECORDING_STOPPED)
    if not failed:
        return None
    reason = str(failed).split(": cannot write: ", 1)[-1].split(";", 1)[0]
    kept = messages_on_disk(bag)
    return (
        f"recording stopped at t = {float(plant.get('t', 0.0)):.2f} s: {reason}; {kept} messages are safely on "
        f"disk in {bag}; the loop was stopped (0 V); rebuild the bag with `flexjoint recover {bag}`"
    )


def _log_text(log: Path) -> str:
    """What a process has written to its log so far ("" before it exists)."""
    try:
        return log.read_text(errors="replace")
    except OSError:
        return ""


def _log_lines(log: Path) -> list[str]:
    return _log_text(log).splitlines()


def _after_last(lines: Sequence[str], marker: str) -> str | None:
    """What follows ``marker`` on the last of ``lines`` that has it, else None."""
    return next((line.split(marker, 1)[1] for line in reversed(lines) if marker in line), None)


def _has_final_line(log: Path, marker: str) -> bool:
    """``marker`` on a whole line of ``log`` (written to its end): the node's last counters are in."""
    text = _log_text(log)
    at = text.rfind(marker)
    return at >= 0 and "\n" in text[at:]


def _plant_done(log: Path) -> bool:
    return DONE_MARKER in _log_text(log)


def verify_done(logs: Path, expected_steps: int, nodes: dict[str, dict[str, Any]] | None = None) -> None:
    """ "done" came over DDS; the plant process's own last log line is the proof: every sample.
    ``nodes``: :func:`final_counters` of ``logs``, where the caller has read them already."""
    plant = seat_counters(final_counters(logs) if nodes is None else nodes)
    steps = None if plant is None else plant.get("steps")
    if not isinstance(steps, int) or steps < expected_steps:
        msg = (
            f"the run ended after {steps if isinstance(steps, int) else 'an unknown number'} of its "
            f"{expected_steps} samples by the plant's own count (its last log line): it was told it was done, "
            f"and it was not; see {logs}"
        )
        raise RunError(msg)


def _own_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def final_counters(logs: Path) -> dict[str, dict[str, Any]]:
    """Each node's last counters, from the JSON of its final log line (in whichever process's log:
    composed, the plant and the controller share one)."""
    texts = [_log_lines(log) for log in sorted(logs.glob("*.log"))]
    out: dict[str, dict[str, Any]] = {}
    for node, marker in FINAL_MARKERS.items():
        for lines in texts:
            if (text := _after_last(lines, marker)) is not None:
                with contextlib.suppress(ValueError):
                    out[node] = json.loads(text)
            if node in out:
                break
    return out


def seat_counters(nodes: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The final counters of the node in the plant's seat: the simulated plant's, or the hardware
    node's (``--hardware``: it reports the plant's counters under the same names)."""
    return nodes.get("plant") or nodes.get("hardware")


def real_time_report(plant: dict[str, Any], samples: int) -> tuple[dict[str, Any], str | None]:
    """The on-time accounting of a run and, when real time was not held, the warning line."""
    rt = {
        k: plant.get(k)
        for k in (
            "samples_on_time",
            "samples_late",
            "samples_skipped",
            "on_time_fraction",
            "longest_skip_s",
            "lateness_p99_s",
            "lateness_max_s",
        )
    }
    frac = rt["on_time_fraction"]
    # fail closed: without the plant's count nothing says real time was held
    rt["held"] = frac is not None and frac >= ON_TIME_REQUIRED
    if rt["held"]:
        return rt, None
    if frac is None:
        return rt, (
            f"WARNING: real time not known: the plant reported no on-time count for its {samples} samples; "
            "results are not representative"
        )
    return rt, (
        f"WARNING: real time not held: {100 * frac:.1f} % of {samples} samples on time "
        f"(required {100 * ON_TIME_REQUIRED:g} %; {rt['samples_late']} late by more than Ts/2, "
        f"{rt['samples_skipped']} skipped, longest gap {1e3 * (rt['longest_skip_s'] or 0):.0f} ms); "
        "results are not representative"
    )


def pace_report(plant: dict[str, Any], wall_s: float, duration: float) -> dict[str, Any]:
    """Lockstep: how closely simulated time kept the pace asked for (information, not a verdict)."""
    return {
        "mode": "lockstep",
        "held": True,  # every sample stepped: the results do not depend on the pace
        "real_time_factor_asked": plant.get("real_time_factor"),
        "real_time_factor": duration / wall_s if wall_s > 0 else None,
        "on_time_fraction": plant.get("on_time_fraction"),
        "samples_late": plant.get("samples_late"),
        "lateness_p99_s": plant.get("lateness_p99_s"),
        "longest_lag_s": plant.get("lateness_max_s"),
        "command_stalls": plant.get("command_stalls"),
        "longest_wait_s": plant.get("longest_wait_s"),
    }


def _cpu_report(nodes: dict[str, dict[str, Any]], steps: int, monitor_cpu: float, wall: float) -> dict[str, Any]:
    """CPU per process and per sample; composed nodes share a process, counted once under both names."""
    cpu: dict[str, Any] = {}
    by_pid: dict[Any, list[str]] = {}
    for node in FINAL_MARKERS:
        if nodes.get(node, {}).get("cpu_s") is not None:
            by_pid.setdefault(nodes[node].get("pid", node), []).append(node)
    for names in by_pid.values():
        c = nodes[names[0]]  # the first node of a process counts from the loop's start
        cpu["+".join(names)] = {
            "cpu_s": c["cpu_s"],
            "wall_s": c["wall_s"],
            "cores": c["cpu_s"] / c["wall_s"] if c["wall_s"] else None,
            "us_per_sample": 1e6 * c["cpu_s"] / steps if steps else None,
        }
    cpu["run_monitor"] = {"cpu_s": monitor_cpu, "us_per_sample": 1e6 * monitor_cpu / steps if steps else None}
    cpu["total_cores"] = sum(v.get("cores") or 0.0 for k, v in cpu.items() if k != "run_monitor") + (
        monitor_cpu / wall if wall > 0 else 0.0
    )
    return cpu


def _report(
    r: _Run,
    args: argparse.Namespace,
    monitor_cpu: float,
    wall: float,
    floor: dict[str, Any] | None,
    workers: FigureWorkers | None,
) -> int:
    from flexjoint_ros.app.figures import plot_run
    from flexjoint_ros.app.report import format_summary, load_run, summarize

    report_start = time.monotonic()
    plan, say, out, bag = r.plan, r.say, r.out, r.bag
    nodes = final_counters(r.logs)
    verify_done(r.logs, plan.expected_steps, nodes)
    data = load_run(bag, namespace=plan.namespace)
    read_s = time.monotonic() - report_start
    summary = summarize(data)
    plant = summary.get("plant") or {}
    if (seat := seat_counters(nodes)) is not None:  # complete, where the last diagnostics may be older
        summary["plant"] = plant = seat
    summary["achieved_control_rate_hz"] = plant.get("achieved_rate_hz")
    for key in ("latency_p50_s", "latency_p99_s", "latency_max_s"):
        summary[key] = plant.get(key)
    summary["mode"] = plan.mode
    summary["composed"] = plan.composed
    summary["processes"] = plan.processes
    summary["nodes_up_s"] = r.nodes_up_s
    summary["namespace"] = plan.namespace
    summary["other_benches"] = sorted(r.monitor.benches)  # seen on /diagnostics: information
    steps = int(plant.get("steps") or 0)
    summary["cpu"] = cpu = _cpu_report(nodes, steps, monitor_cpu, wall)
    summary["controller"] = nodes.get("controller")
    warning = None
    if plan.lockstep:
        rt = pace_report(plant, wall, plan.duration)
    else:
        rt, warning = real_time_report(plant, steps)
        rt["floor"] = floor
    summary["real_time"] = rt
    figures_start = time.monotonic()
    if args.no_plots:
        figures = []
    else:
        draw = workers.plot_run if workers is not None else plot_run
        figures = draw(data, out / "figures", summary=summary)  # its figures are summarize's, as plot_run draws
    summary["figures"] = [str(p) for p in figures]
    now = time.monotonic()
    summary["after_loop_s"] = now - r.loop_end  # the nodes stopped, the bag read, the figures drawn
    summary["report_s"] = now - report_start  # the bag read, the summary and the figures
    summary["report_parts_s"] = {"bag": read_s, "summary": figures_start - report_start - read_s,
                                 "figures": now - figures_start}  # fmt: skip
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    say(format_summary(summary))
    p50, p99 = summary["latency_p50_s"], summary["latency_p99_s"]
    if not plan.lockstep and summary["achieved_control_rate_hz"] is not None:
        say(f"  control rate       {summary['achieved_control_rate_hz']:.1f} Hz (plant ticks)")
    if p50 is not None and p99 is not None:
        say(f"  latency            p50 {p50 * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms (joint_states sent -> command back)")
    frac = rt.get("on_time_fraction")
    if plan.lockstep:
        rtf = rt["real_time_factor"]
        pace = (
            f"; {100 * frac:.2f} % of samples within Ts/2 of their wall-clock time, longest lag "
            f"{1e3 * float(rt.get('longest_lag_s') or 0.0):.1f} ms"
            if isinstance(frac, float)
            else " (unpaced)"
        )
        say(f"  pace               {plan.duration:g} s simulated in {wall:.2f} s (x{rtf:.2f}){pace}")
    elif isinstance(frac, float):
        fl = f"; the machine's floor (a sleeping loop, {FLOOR_S:g} s before the start): " + (
            f"{100 * floor['on_time_fraction']:.2f} %" if floor else "not measured"
        )
        say(
            f"  real time          {100 * frac:.2f} % of samples on time "
            f"({rt['samples_late']} late, {rt['samples_skipped']} skipped, longest gap "
            f"{1e3 * float(rt.get('longest_skip_s') or 0.0):.0f} ms){fl}"
        )
    procs = [k for k in cpu if k not in ("run_monitor", "total_cores")]
    if procs:
        say(
            "  CPU                "
            + ", ".join(f"{n} {cpu[n]['us_per_sample']:.0f} us/sample" for n in procs)
            + f", run monitor {cpu['run_monitor']['us_per_sample']:.0f}; all {cpu['total_cores']:.2f} cores"
        )
    if r.monitor.benches:
        say(f"  other benches      {', '.join(sorted(r.monitor.benches))} on this domain (own topics each)")
    say(f"  bag: {bag}\n  summary: {out / 'summary.json'}" + (f"\n  figures: {out / 'figures'}" if figures else ""))
    if warning is not None:
        print(warning, file=sys.stderr, flush=True)
        if args.strict:
            return 3
    return 0


def _json_default(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return str(x)


def _four_floats(text: str) -> list[float]:
    """``--reference-poles``: four comma-separated numbers."""
    try:
        vals = [float(v) for v in text.replace(" ", ",").split(",") if v]
    except ValueError:
        vals = []
    if len(vals) != 4:
        msg = f"need four numbers WN,ZETA,P3,P4 (e.g. 20,0.6,30,40), got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return vals


def add_run_parser(sub: Any) -> None:
    sp = sub.add_parser("run", help="the loop and its recorder, end to end: a recorded closed-loop run")
    sp.add_argument("--out", type=Path, default=None, help="run directory (default: a new out/run_YYYYmmdd_HHMMSS)")
    sp.add_argument("--force", action="store_true", help="write into a non-empty --out, replacing a run's files there")
    sp.add_argument("--duration", type=float, default=10.0, help="simulated seconds to run (default 10)")
    sp.add_argument("--k", type=float, default=None, help="sliding-surface pole, 1/s (overrides the file)")
    sp.add_argument("--tau", type=float, default=None, help="UDE time constant, s (overrides the file)")
    sp.add_argument(
        "--reference",
        choices=["unit_dc", "paper", "courseware", "poles"],
        default=None,
        help="reference model (overrides the file): unit_dc, a tip-angle set-point (the default file's); "
        "paper, eq. 39, which integrates u_m (the paper's ramp: --reference paper --command step --amplitude 1); "
        "courseware, unit DC with the state feedback's poles; poles: --reference-poles",
    )
    sp.add_argument(
        "--reference-poles",
        type=_four_floats,
        default=None,
        metavar="WN,ZETA,P3,P4",
        help="the reference model by its poles (sets --reference poles): the pair -zeta wn +/- j wn sqrt(1-zeta^2) "
        "and -p3, -p4, unit DC gain; e.g. 20,0.6,30,40 (the state feedback's)",
    )
    sp.add_argument(
        "--law",
        choices=list(LAWS),
        default=None,
        help="control law (overrides the file): ude_smc (the paper's), smc (without the UDE), state_feedback "
        "(the Quanser courseware's full-state feedback)",
    )
    sp.add_argument(
        "--command",
        dest="command_shape",  # not "command": that is the sub-command's name
        choices=list(COMMAND_SHAPES),
        default=None,
        help="u_m shape (overrides the file)",
    )
    sp.add_argument("--amplitude", type=float, default=None, help="u_m amplitude (unit_dc: rad); overrides the file")
    sp.add_argument("--period", type=float, default=None, help="u_m period for square and sine, s")
    sp.add_argument(
        "--lockstep",
        action="store_true",
        help="simulated time (the shipped config's default): the plant steps once per command; results do not "
        "depend on the machine",
    )
    sp.add_argument(
        "--free-running",
        action="store_true",
        help="the plant on the wall clock at rate_hz, as hardware: for timing studies (on-time accounting, "
        "the warning, --strict)",
    )
    sp.add_argument(
        "--rtf",
        type=float,
        default=None,
        help="lockstep: real-time factor, simulated s per wall s (default 1: paced; 0: as fast as it can)",
    )
    sp.add_argument(
        "--separate",
        action="store_true",
        help="the plant and the controller as two processes (default: composed in one, on one executor)",
    )
    sp.add_argument(
        "--hardware",
        metavar="CARD",
        default=None,
        help="the real rig in the plant's seat: the hardware node on a Quanser board (q2_usb, q8_usb, qpid_e, "
        "qube_servo2_usb, ...) or 'fake' (the package's stand-in board); free-running on the board's clock, "
        "the hardware node a process of its own (docs/how-to/hardware.md)",
    )
    sp.add_argument(
        "--recorder-apart",
        action="store_true",
        help="the recorder as a process of its own (default: composed with the plant and the controller)",
    )
    sp.add_argument("--namespace", default=None, help="ROS namespace of the run's nodes and topics (e.g. /bench1)")
    sp.add_argument(
        "--stall-timeout",
        type=float,
        default=10.0,
        help="lockstep: fail when the plant has waited this long for a command (default 10 s)",
    )
    sp.add_argument("--params-file", type=Path, default=None, help="parameters (default: the package's flexjoint.yaml)")
    sp.add_argument(
        "--record-loop",
        action="store_true",
        help="also record /clock in lockstep (joint_states and motor_voltage are recorded by default)",
    )
    sp.add_argument("--startup-timeout", type=float, default=20.0, help="seconds to wait for each node (default 20)")
    sp.add_argument("--no-plots", action="store_true", help="no figures")
    sp.add_argument(
        "--strict",
        action="store_true",
        help=f"free-running: exit 3 when fewer than {100 * ON_TIME_REQUIRED:g} %% of the samples were on time",
    )
    sp.add_argument("--quiet", action="store_true", help="no progress bar or summary on stdout")
    sp.add_argument(
        "--live",
        action="store_true",
        help="serve the running loop to Foxglove (WebSocket on 127.0.0.1, the live node's port: 8765)",
    )
    sp.add_argument("--live-port", type=int, default=None, help="--live: the port (0: any free one; default 8765)")
    sp.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    if not math.isfinite(args.duration) or args.duration <= 0:
        msg = f"--duration must be a positive number of seconds, got {args.duration}"
        raise ParameterError(msg)
    if args.rtf is not None and not (math.isfinite(args.rtf) and 0.0 <= args.rtf <= 1000.0):
        msg = f"--rtf must be between 0 (as fast as it can) and 1000, got {args.rtf}"
        raise ParameterError(msg)
    return run(args)
