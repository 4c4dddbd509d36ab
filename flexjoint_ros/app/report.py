"""A recorded run read back: its internals and true state as arrays, and the summary metrics."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_ros.errors import BagError
from flexjoint_ros.io.bag import TopicScan, scan_bag
from flexjoint_ros.io.cdr import JOINT_STATE, JointStateCodec, deserialize, header_stamps
from flexjoint_ros.io.diagnostics import status_values
from flexjoint_ros.parameters.files import namespace_prefix
from flexjoint_ros.runtime.controller import INTERNALS_LABELS
from flexjoint_ros.runtime.plant import STATE_LABELS

__all__ = [
    "RunData",
    "format_summary",
    "join_on_stamps",
    "load_run",
    "summarize",
    "tip_excursion",
    "tip_excursion_at",
    "topic_rates",
    "true_tip",
]

INTERNALS = "/controller/internals"
#: The topics the report reads as messages; the others it reads in bulk.
DECODED = ("/parameter_events", "/diagnostics")
#: The message types whose first field is a std_msgs/Header.
STAMPED = frozenset({JOINT_STATE, "diagnostic_msgs/msg/DiagnosticArray"})
STATE = "/plant/state"
# Column indices of the documented layouts (runtime/controller.py INTERNALS_LABELS, nodes/plant_node.py).
I_STAMP, I_U, I_URAW, I_SIGMA, I_EHAT, I_UEQ, I_UN, I_UM, I_ERR = range(9)
I_Z = slice(9, 13)
I_ZM = slice(13, 17)
N_INTERNALS = 17
S_STAMP, S_T, S_THETA, S_ALPHA, S_THETA_DOT, S_ALPHA_DOT, S_V = range(7)


@dataclass
class RunData:
    path: Path
    topics: dict[str, TopicScan]
    internals: np.ndarray  # (N, N_INTERNALS)
    state: np.ndarray | None  # (M, 7)
    gain_events: list[tuple[float, str, float]]  # (stamp s, name, value)
    diagnostics: dict[str, Any] | None  # the plant's last status
    controller: dict[str, Any] | None = None  # the controller's last status


def _bench(path: Path, topics: dict[str, TopicScan], namespace: str | None) -> str:
    """The namespace of the bench to read ("" at the root): ``namespace``, or the one the bag holds."""
    have = sorted(t for t, d in topics.items() if d.count)
    if namespace is not None:
        ns = namespace_prefix(namespace)
        if ns + INTERNALS not in have:
            msg = f"{path}: no {ns + INTERNALS} messages to plot (recorded topics: {have})"
            raise BagError(msg)
        return ns
    benches = [t[: -len(INTERNALS)] for t in have if t.endswith(INTERNALS)]
    if not benches:
        msg = f"{path}: no {INTERNALS} messages to plot (recorded topics: {have}); record the controller's internals"
        raise BagError(msg)
    if len(benches) > 1:
        msg = (
            f"{path}: the bag holds {len(benches)} benches ({[b or '/' for b in benches]}); choose one with --namespace"
        )
        raise BagError(msg)
    return benches[0]


def load_run(path: str | Path, *, namespace: str | None = None) -> RunData:
    """A run's bag read back: the bench in ``namespace``, or the only one the bag holds."""
    path = Path(path)
    topics = scan_bag(path, decode=DECODED)
    if not topics or all(not td.count for td in topics.values()):
        msg = f"{path}: the bag has no messages"
        raise BagError(msg)
    ns = _bench(path, topics, namespace)
    internals = _rows(topics[ns + INTERNALS], INTERNALS_LABELS)
    if internals is None:
        msg = f"{path}: {ns + INTERNALS} messages do not have the {N_INTERNALS}-value rows of this package"
        raise BagError(msg)
    st = topics.get(ns + STATE)
    state = _rows(st, STATE_LABELS) if st is not None and st.count else None
    events: list[tuple[float, str, float]] = []
    for ev in _decoded(topics, "/parameter_events"):
        if ev.node == ns + "/controller":
            for p in ev.changed_parameters:
                if p.name in ("k", "tau"):
                    events.append((ev.stamp.sec + ev.stamp.nanosec * 1e-9, p.name, float(p.value.double_value)))
    last = _last_statuses(topics)  # status names are the nodes' names without the leading slash
    own = ns.lstrip("/") + "/" if ns else ""
    return RunData(
        path,
        topics,
        internals,
        state,
        events,
        last.get(own + "plant") or last.get(own + "hardware"),
        last.get(own + "controller"),
    )


def _decoded(topics: dict[str, TopicScan], topic: str) -> list[Any]:
    td = topics.get(topic)
    return td.msgs if td is not None else []


def _rows(td: TopicScan, labels: str) -> np.ndarray | None:
    """A topic's rows of ``labels`` (stamp first, in seconds): from one JointState per row named by the
    labels (the recorder's form), or from batched Float64MultiArray rows (the wire's form; earlier bags)."""
    names = labels.split(",")
    if td.msgtype == JOINT_STATE:
        bulk = JointStateCodec(names[1:]).decode_many(td.raw)
        if bulk is not None:  # every message of the recorder's one shape: decoded as one array
            stamps, positions = bulk
            return np.column_stack([stamps, positions])
        msgs = [deserialize(r, JOINT_STATE) for r in td.raw]  # another shape: message by message
        if any(list(m.name) != names[1:] for m in msgs):
            return None
        each = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs]
        return np.column_stack([each, np.array([m.position for m in msgs], dtype=np.float64)])
    flat = [np.asarray(deserialize(r, td.msgtype).data, dtype=np.float64) for r in td.raw]
    if any(f.size % len(names) or not f.size for f in flat):
        return None
    return np.concatenate(flat).reshape(-1, len(names))


def _last_statuses(topics: dict[str, TopicScan]) -> dict[str, dict[str, Any]]:
    """Each node's last status on /diagnostics, decoded."""
    last: dict[str, dict[str, Any]] = {}
    for array in _decoded(topics, "/diagnostics"):
        for status in array.status:
            last[status.name] = status_values(status)
    return last


def join_on_stamps(stamps: np.ndarray, values: np.ndarray, at: np.ndarray) -> tuple[list[int], np.ndarray] | None:
    """The indices of ``at`` that ``stamps`` has (to the microsecond) and ``values`` there;
    None when fewer than half match (the two were not recorded together)."""
    table = dict(zip(np.round(stamps, 6), values))
    vals = [table.get(k) for k in np.round(at, 6)]
    idx = [i for i, v in enumerate(vals) if v is not None]
    if len(idx) < 0.5 * len(at):
        return None
    return idx, np.array([vals[i] for i in idx])


def true_tip(run: RunData) -> tuple[list[int], np.ndarray] | None:
    """The rows of the internals that plant/state has, and the true tip angle at each, joined on the stamp."""
    if run.state is None:
        return None
    return join_on_stamps(
        run.state[:, S_STAMP], run.state[:, S_THETA] + run.state[:, S_ALPHA], run.internals[:, I_STAMP]
    )


def tip_excursion(set_point: np.ndarray, tip: np.ndarray) -> tuple[float, float]:
    """The tip's largest excursion past its set-point, in the direction the set-point last moved
    (rad), and as a fraction of that move; (0, 0) if it never went past. The run starts at 0."""
    worst, frac, _ = tip_excursion_at(set_point, tip)
    return worst, frac


def tip_excursion_at(set_point: np.ndarray, tip: np.ndarray) -> tuple[float, float, int | None]:
    """:func:`tip_excursion` and the sample where it happened (None if never past)."""
    worst, worst_frac, at = 0.0, 0.0, None
    before, now = 0.0, float(set_point[0])
    for i, (r, y) in enumerate(zip(set_point.tolist(), tip.tolist())):
        if r != now:
            before, now = now, r
        step = now - before
        if step:
            past = (y - now) * (1.0 if step > 0 else -1.0)
            if past > worst:
                worst, worst_frac, at = past, past / abs(step), i
    return worst, worst_frac, at


def summarize(run: RunData) -> dict[str, Any]:
    it = run.internals
    joined = true_tip(run)
    true_e, past = None, None
    if joined is not None:
        idx, tip = joined
        true_e = tip - it[idx, I_ZM][:, 0]  # the true tip angle minus y_m
        # a set-point where the model has unit DC gain (u_m is the tip angle asked for): its excursion
        if (run.controller or {}).get("reference_model") in ("unit_dc", "courseware", "poles"):  # unit DC
            past = tip_excursion_at(it[idx, I_UM], tip)
    e = true_e if true_e is not None else it[:, I_ERR]
    stamps = it[:, I_STAMP]
    dt = np.diff(stamps)
    ts = float(np.median(dt)) if dt.size else float("nan")
    limit = (run.diagnostics or {}).get("voltage_limit", 10.0)
    applied = run.state[:, S_V] if run.state is not None else np.clip(it[:, I_U], -limit, limit)
    counts = topic_rates(run.topics, it[:, I_STAMP])
    return {
        "bag": str(run.path),
        "control_steps": int(it.shape[0]),
        "duration_s": float(stamps[-1] - stamps[0]) if stamps.size > 1 else 0.0,
        "rms_tracking_error": float(np.sqrt(np.mean(e**2))),
        "max_abs_tracking_error": float(np.max(np.abs(e))),
        "tip_past_set_point_rad": None if past is None else past[0],
        "tip_past_set_point_fraction": None if past is None else past[1],
        # seconds from the first control step (None: never past, or no true state)
        "tip_past_set_point_at_s": None
        if past is None or past[2] is None
        else float(it[idx[past[2]], I_STAMP] - it[0, I_STAMP]),
        "tracking_error_source": (
            "measured tip angle (the hardware node's encoders, plant/state)"
            if "card" in (run.diagnostics or {})
            else "true tip angle (plant/state)"
            if true_e is not None
            else "measured tip angle"
        ),
        "max_abs_voltage": float(np.max(np.abs(it[:, I_U]))),
        "max_abs_demand": float(np.max(np.abs(it[:, I_URAW]))),
        "time_at_voltage_limit_s": float(np.count_nonzero(np.abs(applied) >= limit * (1 - 1e-9)) * ts),
        "voltage_limit": limit,
        "gain_changes": [{"stamp": s, "name": n, "value": v} for s, n, v in run.gain_events],
        "topics": counts,
        "plant": run.diagnostics,
    }


def _rate(times: np.ndarray) -> float | None:
    span = float(times[-1] - times[0]) if times.size > 1 else 0.0
    return (times.size - 1) / span if span > 0 else None


def topic_rates(topics: dict[str, TopicScan], loop_stamps: np.ndarray) -> dict[str, dict[str, Any]]:
    """Each topic's message count and rate, in simulated time (``rate_hz``) and in receive time
    (``wall_rate_hz``).

    A message with a stamped header is timed by its stamp. One without (std_msgs/Float64) is timed
    by its receive time carried onto the loop's clock through the internals recorded one row per
    message, whose receive times pair with their rows' ``loop_stamps``; without those (batched rows),
    its receive time is all there is. An unpaced run
    (``--rtf 0``) thus reports a 1 kHz loop at 1000 Hz, and the wall clock's rate beside it."""
    stamps = {topic: _stamps(td) for topic, td in topics.items()}  # each topic's decoded once
    wall_of_loop = None
    for topic, td in topics.items():
        # the bench's own internals (a bag may hold several benches, each on its own clock)
        own = stamps[topic]
        if topic.endswith(INTERNALS) and own is not None and np.array_equal(own, loop_stamps):
            wall_of_loop = td.t
    out: dict[str, dict[str, Any]] = {}
    for topic, td in sorted(topics.items()):
        wall = td.t
        sim = stamps[topic]
        if sim is None and wall_of_loop is not None and wall.size:
            sim = np.interp(wall, wall_of_loop, loop_stamps)
        out[topic] = {
            "messages": td.count,
            "rate_hz": _rate(sim if sim is not None else wall),
            "wall_rate_hz": _rate(wall),
        }
    return out


def _stamps(td: TopicScan) -> np.ndarray | None:
    """The header stamps (s) of a topic's messages, for the types that begin with a header and when
    they span time."""
    if td.msgtype not in STAMPED or td.count < 2:
        return None
    stamps = header_stamps(td.raw)
    return stamps if stamps[-1] > stamps[0] else None


def _differ(a: float | None, b: float | None) -> bool:
    return (a is None) != (b is None) or (a is not None and b is not None and abs(a - b) > 0.01 * abs(a))


def format_summary(s: dict[str, Any]) -> str:
    lines = [
        f"bag: {s['bag']}",
        f"  control steps      {s['control_steps']} over {s['duration_s']:.3f} s",
        f"  RMS tracking error {s['rms_tracking_error']:.4g} rad ({s['tracking_error_source']})",
        f"  max |e|            {s['max_abs_tracking_error']:.4g} rad",
    ]
    if s.get("tip_past_set_point_rad") is not None:
        lines.append(
            f"  tip past set-point {s['tip_past_set_point_rad']:.4g} rad at most "
            f"({s['tip_past_set_point_fraction']:.1%} of the step; true tip angle)"
        )
    lines += [
        f"  max |u|            {s['max_abs_voltage']:.4g} V commanded ({s['max_abs_demand']:.4g} V asked by the law)",
        f"  at the limit       {s['time_at_voltage_limit_s']:.3f} s (+/-{s['voltage_limit']:g} V)",
    ]
    for g in s["gain_changes"]:
        lines.append(f"  set {g['name']} = {g['value']:g} at stamp {g['stamp']:.3f}")
    # The wall clock's rate only where it tells something: an unpaced or slowed run.
    wall = any(_differ(c["rate_hz"], c.get("wall_rate_hz")) for c in s["topics"].values())
    lines.append("  topic                                  messages    rate (Hz)" + ("   wall (Hz)" if wall else ""))
    for t, c in s["topics"].items():
        row = f"  {t:<38} {c['messages']:>8}  {_hz(c['rate_hz']):>11}"
        lines.append(row + (f"  {_hz(c.get('wall_rate_hz')):>10}" if wall else ""))
    return "\n".join(lines)


def _hz(rate: float | None) -> str:
    return f"{rate:.1f}" if rate is not None else "-"
