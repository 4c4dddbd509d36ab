"""``flexjoint run``: plant, controller and recorder as three processes, end to end.

The run directory holds ``params.yaml`` (what the nodes were started with),
``logs/<node>.log``, the bag ``bag/``, the figures ``figures/`` and
``summary.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from flexjoint_ros.app import outdir
from flexjoint_ros.app.launch import node_command
from flexjoint_ros.core.command import COMMAND_SHAPES
from flexjoint_ros.errors import ConfigError, ParameterError, RunError
from flexjoint_ros.io.diagnostics import status_values
from flexjoint_ros.parameters import CONFIGS, RECORDER_PARAMS, ControllerConfig, PlantConfig, load_params_file

__all__ = ["RunError", "add_run_parser", "default_params_file", "run", "verify_done"]

NODES = ("recorder", "plant", "controller")
#: What a run writes into its directory (what --force replaces).
RUN_OWNED = ("bag", "figures", "logs", "params.yaml", "summary.json")
RECORDER_DEFAULT_TOPICS = next(s.default for s in RECORDER_PARAMS if s.name == "topics")
GRACE_S = 5.0
DIAGNOSTICS = "/diagnostics"
OWN_NODES = {"/plant", "/controller", "/recorder"}
#: What the plant logs when it has stepped its duration (nodes/plant_node.py).
DONE_MARKER = "]: duration reached: "
#: Below this fraction of samples on time a run says that real time was not held.
ON_TIME_REQUIRED = 0.99
#: The final line each node logs, with its counters as JSON.
FINAL_MARKERS = {"plant": "plant stopped: ", "controller": "controller stopped: ", "recorder": "recorder stopped: "}


def default_params_file() -> Path:
    """The package's ``config/flexjoint.yaml``: installed share/ first, else the source tree."""
    try:
        from ament_index_python.packages import get_package_share_directory

        p = Path(get_package_share_directory("flexjoint_ros")) / "config" / "flexjoint.yaml"
        if p.exists():
            return p
    except (ImportError, LookupError, OSError):  # no package, not in the index, no AMENT_PREFIX_PATH
        pass  # no ament index here (a pip venv): the installed share/ or the source tree
    for base in (Path(sys.prefix) / "share" / "flexjoint_ros", Path(__file__).resolve().parents[2]):
        p = base / "config" / "flexjoint.yaml"
        if p.exists():
            return p
    msg = "cannot find the package's config/flexjoint.yaml; pass --params-file"
    raise ConfigError(msg)


def _isolated_env() -> tuple[dict[str, str], list[str]]:
    """The environment for the nodes: localhost discovery and a domain of the run's own,
    unless the user's environment chose them."""
    env = dict(os.environ)
    notes = []
    if "ROS_AUTOMATIC_DISCOVERY_RANGE" not in env and "ROS_LOCALHOST_ONLY" not in env:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        notes.append("discovery on this host only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)")
    if "ROS_DOMAIN_ID" not in env:
        env["ROS_DOMAIN_ID"] = str(100 + os.getpid() % 100)
        notes.append(f"domain {env['ROS_DOMAIN_ID']} of this run's own (ROS_DOMAIN_ID)")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env, notes


def _write_params(path: Path, params: dict[str, dict[str, Any]]) -> None:
    import yaml

    doc = {node: {"ros__parameters": values} for node, values in params.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))


def _tail(path: Path, n: int = 15) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join("    " + line for line in lines[-n:]) or "    (empty log)"


class _Procs:
    def __init__(self, logs: Path, env: dict[str, str], params: Path) -> None:
        self.logs, self.env, self.params = logs, env, params
        self.procs: dict[str, subprocess.Popen] = {}
        self._files: list[Any] = []

    def start(self, node: str) -> None:
        log = (self.logs / f"{node}.log").open("w")
        self._files.append(log)
        cmd = node_command(node, params_file=self.params)
        # No nice and no process group tricks: the loop must keep time however its
        # processes are started (separate terminals, a service manager, a launch file).
        self.procs[node] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env)

    def dead(self) -> str | None:
        for node, p in self.procs.items():
            if p.poll() is not None:
                return node
        return None

    def failure(self, node: str, what: str) -> RunError:
        rc = self.procs[node].poll()
        status = f" (exit code {rc})" if rc is not None else ""
        return RunError(
            f"{node} {what}{status}; its last log lines ({self.logs / (node + '.log')}):\n"
            + _tail(self.logs / f"{node}.log")
        )

    def stop(self, nodes: tuple[str, ...], *, grace: float = GRACE_S) -> None:
        """SIGINT, then SIGTERM after a grace period, then SIGKILL."""
        live = [self.procs[n] for n in nodes if n in self.procs and self.procs[n].poll() is None]
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, GRACE_S), (signal.SIGKILL, 2.0)):
            for p in live:
                if p.poll() is None:
                    p.send_signal(sig)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(p.poll() is None for p in live):
                time.sleep(0.05)
            live = [p for p in live if p.poll() is None]
            if not live:
                break

    def close(self) -> None:
        self.stop(tuple(self.procs))
        for f in self._files:
            f.close()


class _Monitor:
    """A small rclpy node of the orchestrator's: discovery, progress, status."""

    def __init__(self, env: dict[str, str]) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        # The monitor lives in the run's isolated scope too (discovery range, domain):
        # a peer on the LAN must not see it, nor receive its latched plant/start.
        for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "ROS_DOMAIN_ID"):
            if key in env:
                os.environ[key] = env[key]
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("flexjoint_run", context=self.ctx, start_parameter_services=False)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.diag: dict[str, Any] = {}  # the plant's status, while it can be trusted
        self.ready: dict[str, dict[str, Any]] = {}  # each node's last status, for the start
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, 10)
        self.foreign: set[str] = set()  # publishers of /diagnostics other than the run's three nodes

    def start_plant(self) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Empty

        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self._start_pub = self.node.create_publisher(Empty, "plant/start", latched)
        self._start_pub.publish(Empty())

    def _on_diagnostics(self, msg: Any) -> None:
        """The recorder's status always; the plant's (progress, "done") only while the run's own
        three nodes are the only publishers of /diagnostics: a forged "done" must not end a run."""
        infos = self.node.get_publishers_info_by_topic(DIAGNOSTICS)
        names = [f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos]
        # a second "/plant" is as foreign as any other name
        strangers = {n for n in names if n not in OWN_NODES or names.count(n) > 1}
        trusted = not strangers
        self.foreign |= strangers
        for status in msg.status:
            # Readiness (who reads what) from anyone: a forgery could only start the loop early.
            if status.name in ("plant", "controller", "recorder"):
                self.ready[status.name] = status_values(status)
            if status.name == "plant" and trusted:
                self.diag = self.ready["plant"]

    def spin_until(self, cond: Callable[[], bool], timeout: float, check: Callable[[], None]) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            check()
            self.ex.spin_once(timeout_sec=0.05)
        return cond()

    def publishers(self, topic: str) -> int:
        return self.node.count_publishers(topic)

    def close(self) -> None:
        import rclpy

        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _has_publisher(monitor: _Monitor, topic: str) -> bool:
    return monitor.publishers(topic) >= 1


def run(args: argparse.Namespace) -> int:
    params_file = args.params_file or default_params_file()
    params: dict[str, dict[str, Any]] = {n: {} for n in NODES}
    params.update(load_params_file(params_file))  # ConfigError names the file, node and key
    if args.out is not None:
        outdir.check(args.out, RUN_OWNED, force=args.force, command="run")
    # Command-line options over the file, checked by the same validators as the nodes.
    ctrl, plant, rec = params["controller"], params["plant"], params["recorder"]
    for key in ("k", "tau"):
        if getattr(args, key) is not None:
            ctrl[key] = float(getattr(args, key))
    for opt, key in (("reference", "reference_model"), ("command_shape", "command_shape")):
        if getattr(args, opt) is not None:
            ctrl[key] = getattr(args, opt)
    for opt, key in (("amplitude", "command_amplitude"), ("period", "command_period")):
        if getattr(args, opt) is not None:
            ctrl[key] = float(getattr(args, opt))
    if args.lockstep:
        plant["lockstep"] = ctrl["lockstep"] = True
    loop_topics = ["joint_states", "motor_voltage"] + (["/clock"] if args.lockstep or plant.get("lockstep") else [])
    if args.record_loop:
        rec["topics"] = list(rec.get("topics", RECORDER_DEFAULT_TOPICS)) + loop_topics
    plant["duration"] = float(args.duration)
    plant["wait_for_controller"] = True
    # the controller, and the recorder where it records the 1 kHz topics: a bag from the first sample
    plant["wait_for_subscribers"] = 2 if args.record_loop else 1
    plant["wait_for_start"] = True  # sent once the recorder has matched every topic
    if ("rate_hz" in plant or "rate_hz" in ctrl) and plant.get("rate_hz", 1000.0) != ctrl.get("rate_hz", 1000.0):
        msg = f"{params_file}: plant rate_hz and controller rate_hz differ; the loop needs one rate"
        raise ConfigError(msg)
    if plant.get("lockstep", False) != ctrl.get("lockstep", False):
        msg = f"{params_file}: lockstep must be the same for the plant and the controller"
        raise ConfigError(msg)
    rec["output"] = "bag"  # the run directory's, once it exists
    configs = {}
    for node, values in params.items():
        try:
            configs[node] = CONFIGS[node].from_params(values)
        except ParameterError as exc:
            msg = f"{node}: {exc}"
            raise ConfigError(msg) from None
    # Only once everything checked out; a default directory is a fresh one, never shared.
    if args.out is not None:
        out = outdir.claim(args.out, RUN_OWNED, force=args.force, command="run")
    else:
        out = outdir.fresh(Path("out"), "run")
    bag = out / "bag"
    rec["output"] = str(bag.resolve())
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    run_params = out / "params.yaml"
    _write_params(run_params, params)
    env, notes = _isolated_env()

    def say(*a: object) -> None:
        if not args.quiet:
            print(*a, flush=True)

    c, plant_cfg = configs["controller"], configs["plant"]
    assert isinstance(c, ControllerConfig) and isinstance(plant_cfg, PlantConfig)
    lockstep = plant_cfg.lockstep
    period = f", period {c.command_period:g} s" if c.command_shape != "step" else ""
    shape = f"{c.command_shape} {c.command_amplitude:g}{period}"
    say(
        f"flexjoint run: {args.duration:g} s, {'lockstep' if lockstep else 'free-running'}, "
        f"k={c.k:g} 1/s, tau={c.tau:g} s, reference {c.reference_model}, u_m {shape}; " + "; ".join(notes)
    )
    say(f"  parameters: {params_file} -> {run_params}")

    procs = _Procs(logs, env, run_params)
    monitor = _Monitor(env)
    failure: RunError | None = None
    started = time.monotonic()

    def check() -> None:
        node = procs.dead()
        if node == "recorder" and running and (why := _recording_failure(logs, bag, monitor.diag)):
            raise RunError(why)
        if node is not None:
            raise procs.failure(node, "exited during start-up" if not running else "died during the run")

    running = False
    try:
        procs.start("recorder")
        if not monitor.spin_until(lambda: "recorder" in monitor.ready, args.startup_timeout, check):
            raise procs.failure("recorder", f"was not discovered within {args.startup_timeout:g} s")
        # Both at once (each takes a second or two to import); the plant waits
        # for the controller before it steps.
        procs.start("plant")
        procs.start("controller")
        for node, topic in (("plant", "joint_states"), ("controller", "motor_voltage")):
            if not monitor.spin_until(functools.partial(_has_publisher, monitor, topic), args.startup_timeout, check):
                raise procs.failure(node, f"was not discovered within {args.startup_timeout:g} s")
        needed = ["/plant/state", "/controller/internals"]
        if args.record_loop:
            needed += ["/" + t.lstrip("/") for t in loop_topics]

        def matched() -> bool:
            """The recorder reads every topic, and the writers see it (no first batch lost)."""
            m = monitor.ready.get("recorder", {}).get("matched_publishers") or {}
            recorder = all(m.get(t, 0) >= 1 for t in needed)
            writers = (monitor.ready.get("plant", {}).get("state_readers", 0) >= 1) and (
                monitor.ready.get("controller", {}).get("internals_readers", 0) >= 1
            )
            return recorder and writers

        if not monitor.spin_until(matched, args.startup_timeout, check):
            raise procs.failure("recorder", f"did not match {needed} within {args.startup_timeout:g} s")
        monitor.start_plant()
        say(f"  nodes up after {time.monotonic() - started:.1f} s; running")
        monitor_cpu0 = _own_cpu()
        running = True
        bar = None
        if not args.quiet:
            from tqdm import tqdm

            bar = tqdm(
                total=args.duration,
                unit="s",
                mininterval=0.5,
                bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} s simulated [{elapsed}]",
            )
        # Free-running, simulated time keeps pace with the wall clock; lockstep
        # may be slower: allow it 20x real time before calling it stuck.
        budget = args.duration * (20.0 if lockstep else 2.0) + 10.0

        def progress() -> None:
            check()
            if bar is not None and monitor.diag:
                t = min(float(monitor.diag.get("t", 0.0)), args.duration)
                if t > bar.n:
                    bar.update(t - bar.n)

        # "Done" is what the run's own plant process writes to its log, which no peer can
        # forge; /diagnostics only moves the progress bar.
        done = monitor.spin_until(functools.partial(_plant_done, logs / "plant.log"), budget, progress)
        if bar is not None:
            bar.update(max(0.0, min(float(monitor.diag.get("t", 0.0)), args.duration) - bar.n))
            bar.close()
        if not done:
            forged = (
                f"; {DIAGNOSTICS} also had other publishers ({sorted(monitor.foreign)}), so the run could not "
                "trust its progress and ignored it"
                if monitor.foreign
                else ""
            )
            raise RunError(
                f"the plant did not reach {args.duration:g} s of simulated time within {budget:g} s "
                f"(at {monitor.diag.get('t', 0.0):.2f} s){forged}; see {logs}"
            )
        running = False
        monitor_cpu = _own_cpu() - monitor_cpu0
    except RunError as exc:
        failure = exc
    except KeyboardInterrupt:
        failure = RunError("interrupted; the bag recorded so far is kept")
    finally:
        procs.stop(("controller", "plant"))
        # The recorder takes what is queued for it before it closes the bag.
        procs.stop(("recorder",), grace=60.0)
        procs.close()
        monitor.close()
    if failure is not None:
        if "flexjoint recover" in str(failure):
            raise failure  # it says what is on disk already
        if (bag / "metadata.yaml").exists():
            failure = RunError(f"{failure}\n  the bag recorded so far is closed and kept: {bag}")
        elif bag.exists():
            failure = RunError(
                f"{failure}\n  the bag is incomplete (no metadata.yaml); its flushed chunks are kept: "
                f"rebuild it with `flexjoint recover {bag}`"
            )
        raise failure
    expected = round(args.duration * plant_cfg.rate_hz)
    return _report(out, bag, args, say, lockstep, logs, monitor_cpu, expected)


def _recording_failure(logs: Path, bag: Path, plant: dict[str, Any]) -> str | None:
    """What to say when the recorder stopped on a write error (a full disk), or None."""
    from flexjoint_ros.io.bag import messages_on_disk

    rec = final_counters(logs).get("recorder") or {}
    if not rec.get("failed"):
        return None
    reason = str(rec["failed"]).split(": cannot write: ", 1)[-1].split(";", 1)[0]
    kept = messages_on_disk(bag)
    return (
        f"recording stopped at t = {float(plant.get('t', 0.0)):.2f} s: {reason}; {kept} messages are safely on "
        f"disk in {bag}; the loop was stopped (0 V); rebuild the bag with `flexjoint recover {bag}`"
    )


def _plant_done(log: Path) -> bool:
    try:
        return DONE_MARKER in log.read_text(errors="replace")
    except OSError:
        return False


def verify_done(logs: Path, expected_steps: int, nodes: dict[str, dict[str, Any]] | None = None) -> None:
    """ "done" came over DDS; the plant process's own last log line is the proof: every sample.
    ``nodes``: :func:`final_counters` of ``logs``, where the caller has read them already."""
    plant = (final_counters(logs) if nodes is None else nodes).get("plant")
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
    """Each node's last counters, from the JSON of its final log line."""
    out: dict[str, dict[str, Any]] = {}
    for node, marker in FINAL_MARKERS.items():
        try:
            lines = (logs / f"{node}.log").read_text(errors="replace").splitlines()
        except OSError:
            continue
        for line in reversed(lines):
            if marker in line:
                with contextlib.suppress(ValueError):
                    out[node] = json.loads(line.split(marker, 1)[1])
                break
    return out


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
    rt["held"] = frac is None or frac >= ON_TIME_REQUIRED
    if frac is None or rt["held"]:
        return rt, None
    return rt, (
        f"WARNING: real time not held: {100 * frac:.1f} % of {samples} samples on time "
        f"(required {100 * ON_TIME_REQUIRED:g} %; {rt['samples_late']} late by more than Ts/2, "
        f"{rt['samples_skipped']} skipped, longest gap {1e3 * (rt['longest_skip_s'] or 0):.0f} ms); "
        "results are not representative"
    )


def _report(
    out: Path,
    bag: Path,
    args: argparse.Namespace,
    say: Callable[..., None],
    lockstep: bool,
    logs: Path,
    monitor_cpu: float,
    expected_steps: int,
) -> int:
    from flexjoint_ros.app.figures import plot_run
    from flexjoint_ros.app.report import format_summary, load_run, summarize

    nodes = final_counters(logs)
    verify_done(logs, expected_steps, nodes)
    data = load_run(bag)
    summary = summarize(data)
    plant = summary.get("plant") or {}
    summary["achieved_control_rate_hz"] = plant.get("achieved_rate_hz")
    summary["latency_p50_s"] = plant.get("latency_p50_s")
    summary["latency_p99_s"] = plant.get("latency_p99_s")
    summary["latency_max_s"] = plant.get("latency_max_s")
    summary["mode"] = "lockstep" if lockstep else "free-running"
    if "plant" in nodes:  # the final counters are the complete ones (the last diagnostics may be older)
        summary["plant"] = plant = nodes["plant"]
        for key in ("achieved_rate_hz", "latency_p50_s", "latency_p99_s", "latency_max_s"):
            summary[key.replace("achieved_rate_hz", "achieved_control_rate_hz")] = plant.get(key)
    steps = int(plant.get("steps") or 0)
    cpu: dict[str, Any] = {}
    for node in ("plant", "controller", "recorder"):
        c = nodes.get(node, {})
        if c.get("cpu_s") is not None:
            cpu[node] = {
                "cpu_s": c["cpu_s"],
                "wall_s": c["wall_s"],
                "cores": c["cpu_s"] / c["wall_s"] if c["wall_s"] else None,
                "us_per_sample": 1e6 * c["cpu_s"] / steps if steps else None,
            }
    cpu["run_monitor"] = {"cpu_s": monitor_cpu, "us_per_sample": 1e6 * monitor_cpu / steps if steps else None}
    cpu["total_cores"] = sum(v["cores"] or 0.0 for k, v in cpu.items() if k != "run_monitor") + (
        monitor_cpu / cpu["plant"]["wall_s"] if "plant" in cpu and cpu["plant"]["wall_s"] else 0.0
    )
    summary["cpu"] = cpu
    summary["controller"] = nodes.get("controller")
    rt: dict[str, Any] = {"held": True, "mode": "lockstep"}
    warning = None
    if not lockstep:
        rt, warning = real_time_report(plant, steps)
    summary["real_time"] = rt
    figures = [] if args.no_plots else plot_run(data, out / "figures")
    summary["figures"] = [str(p) for p in figures]
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    say(format_summary(summary))
    rate = summary["achieved_control_rate_hz"]
    p50, p99 = summary["latency_p50_s"], summary["latency_p99_s"]
    if rate is not None:
        say(f"  control rate       {rate:.1f} Hz (plant ticks)")
    if p50 is not None and p99 is not None:
        say(f"  latency            p50 {p50 * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms (joint_states sent -> command back)")
    frac = rt.get("on_time_fraction")
    if not lockstep and isinstance(frac, float):
        say(
            f"  real time          {100 * frac:.2f} % of samples on time "
            f"({rt['samples_late']} late, {rt['samples_skipped']} skipped, longest gap "
            f"{1e3 * float(rt.get('longest_skip_s') or 0.0):.0f} ms)"
        )
    if "plant" in cpu and "controller" in cpu:
        say(
            "  CPU                "
            + ", ".join(
                f"{n} {cpu[n]['us_per_sample']:.0f} us/sample" for n in ("plant", "controller", "recorder") if n in cpu
            )
            + f", run monitor {cpu['run_monitor']['us_per_sample']:.0f}; all {cpu['total_cores']:.2f} cores"
        )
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


def add_run_parser(sub: Any) -> None:
    sp = sub.add_parser("run", help="plant, controller and recorder as processes: a recorded closed-loop run")
    sp.add_argument("--out", type=Path, default=None, help="run directory (default: a new out/run_YYYYmmdd_HHMMSS)")
    sp.add_argument("--force", action="store_true", help="write into a non-empty --out, replacing a run's files there")
    sp.add_argument("--duration", type=float, default=10.0, help="simulated seconds to run (default 10)")
    sp.add_argument("--k", type=float, default=None, help="sliding-surface pole, 1/s (overrides the file)")
    sp.add_argument("--tau", type=float, default=None, help="UDE time constant, s (overrides the file)")
    sp.add_argument(
        "--reference",
        choices=["unit_dc", "paper"],
        default=None,
        help="reference model (overrides the file): unit_dc, a tip-angle set-point (the default file's); "
        "paper, eq. 39, which integrates u_m (the paper's ramp: --reference paper --command step --amplitude 1)",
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
    sp.add_argument("--lockstep", action="store_true", help="deterministic: the plant drives simulated time")
    sp.add_argument("--params-file", type=Path, default=None, help="parameters (default: the package's flexjoint.yaml)")
    sp.add_argument(
        "--record-loop",
        action="store_true",
        help="also record the raw 1 kHz joint_states and motor_voltage (and /clock in lockstep); costs CPU",
    )
    sp.add_argument("--startup-timeout", type=float, default=20.0, help="seconds to wait for each node (default 20)")
    sp.add_argument("--no-plots", action="store_true", help="no figures")
    sp.add_argument(
        "--strict",
        action="store_true",
        help=f"exit 3 when fewer than {100 * ON_TIME_REQUIRED:g} %% of the samples were on time (real time not held)",
    )
    sp.add_argument("--quiet", action="store_true", help="no progress bar or summary on stdout")
    sp.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    if not math.isfinite(args.duration) or args.duration <= 0:
        msg = f"--duration must be a positive number of seconds, got {args.duration}"
        raise ParameterError(msg)
    return run(args)
