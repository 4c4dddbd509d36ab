"""The ``flexjoint`` command: ``paper``, ``sweep`` and friends."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from flexjoint_ros.errors import FlexjointError

__all__ = ["FORCE_HELP", "main"]

FORCE_HELP = "write into a non-empty --out, replacing only the files this command writes there"


def _floats(text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        msg = f"expected comma-separated numbers, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not vals:
        msg = "expected at least one number"
        raise argparse.ArgumentTypeError(msg)
    return vals


def _four(text: str) -> list[float]:
    vals = _floats(text)
    if len(vals) != 4:
        msg = f"need four numbers WN,ZETA,P3,P4, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return vals


def _cmd_paper(args: argparse.Namespace) -> int:
    from flexjoint_ros.app import outdir
    from flexjoint_ros.app.paper import format_table, run_paper

    outdir.claim(args.out, ["paper.json", "paper_*.png"], force=args.force, command="paper")
    report = run_paper(args.out, plots=not args.no_plots)
    print("Shendge & Suryawanshi (WCECS 2011), Section V: unit-step u_m, 10 s, 40 % uncertainty, d = 2 sin t")
    print(format_table(report))
    figures = "" if args.no_plots else ", one PNG per case and paper_without_ude.png"
    print(f"\nwrote {args.out / 'paper.json'}{figures}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from flexjoint_ros.app import outdir
    from flexjoint_ros.app.cluster import execution_from_args
    from flexjoint_ros.app.sweep import FILES, run_sweep

    outdir.check(args.out, FILES, force=args.force, command="sweep")  # refused before the work
    report = run_sweep(
        args.out,
        execution=execution_from_args(args),
        k=args.k,
        tau=args.tau,
        uncertainty=args.uncertainty,
        plant=args.plant,
        reference=args.reference,
        sample_time=args.sample_time,
        duration=args.duration,
        voltage_limit=None if args.voltage_limit <= 0 else args.voltage_limit,
        counts_per_rev=None if args.counts_per_rev <= 0 else args.counts_per_rev,
        show_progress=not args.quiet,
    )

    def rms(r: dict) -> float:
        return float("inf") if r["rms_tracking_error"] is None else r["rms_tracking_error"]

    def at(r: dict) -> str:
        value = "diverged" if r["rms_tracking_error"] is None else f"{r['rms_tracking_error']:.4g} rad"
        limit = f", {r['time_at_limit_s']:.2g} s at the voltage limit" if r.get("time_at_limit_s") else ""
        return f"{value} at k={r['k']:g}, tau={r['tau'] * 1e3:g} ms, uncertainty {r['uncertainty']:.0%}{limit}"

    best, worst = min(report["runs"], key=rms), max(report["runs"], key=rms)
    print(f"{len(report['runs'])} runs; best RMS {at(best)}; worst {at(worst)}")
    print(f"wrote {args.out / 'sweep.json'}, {args.out / 'sweep.csv'} and {args.out / 'sweep.png'}")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from flexjoint_ros.app import outdir
    from flexjoint_ros.app.compare import format_ros, format_tables, run_compare

    files = ["compare.json", "compare_trajectories.png", "compare_rms.png", "ros_*"]
    outdir.check(args.out, files, force=args.force, command="compare")  # refused before the work
    report = run_compare(
        args.out, plots=not args.no_plots, laws=args.laws, ros=args.ros, poles=args.poles, rig=args.rig
    )
    s = report["settings"]
    print(f"{s['plant']}; {s['set_point']}, {s['duration_s']:g} s at 1 kHz, +/-10 V; errors: {s['errors']}")
    print(format_tables(report))
    if args.ros:
        print("\n" + format_ros(report))
    runs = f", the runs through the nodes in {args.out}/ros_<law>/" if args.ros else ""
    print(f"\nwrote {args.out / 'compare.json'}" + ("" if args.no_plots else " and two figures") + runs)
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from flexjoint_ros.app import outdir
    from flexjoint_ros.app.figures import FIGURES, plot_run
    from flexjoint_ros.app.report import format_summary, load_run, summarize
    from flexjoint_ros.io.bag import bag_directory

    bag = bag_directory(args.bag)  # `plot bag/bag_0.mcap` is the bag bag/: figures beside it, not inside
    out = args.out if args.out is not None else bag.parent / (bag.name + "_figures")
    outdir.check(out, FIGURES, force=args.force, command="plot")
    run = load_run(args.bag, namespace=args.namespace)
    outdir.claim(out, FIGURES, force=args.force, command="plot")
    summary = summarize(run)
    print(format_summary(summary), flush=True)  # the figures take longer: the summary first
    paths = plot_run(run, out, summary=summary)
    print("figures: " + ", ".join(str(p) for p in paths))
    return 0


def _cmd_recover(args: argparse.Namespace) -> int:
    from flexjoint_ros.io.bag import recover

    out, counts = recover(args.bag, args.out, force=args.force)
    print(f"recovered {sum(counts.values())} messages into {out}:")
    for topic, n in sorted(counts.items()):
        print(f"  {topic:<38} {n:>8}")
    return 0


def _cmd_rig_check(args: argparse.Namespace) -> int:
    from flexjoint_ros.app.rigcheck import format_check, rig_check
    from flexjoint_ros.app.runplan import default_params_file
    from flexjoint_ros.errors import ConfigError, ParameterError
    from flexjoint_ros.parameters import HardwareConfig, load_params_file

    path = args.params_file or default_params_file()
    given = dict(load_params_file(path).get("hardware", {}))
    if args.card is not None:
        given["card_type"] = args.card
    if args.card_id is not None:
        given["card_id"] = args.card_id
    try:
        cfg = HardwareConfig.from_params(given)
    except ParameterError as exc:
        raise ConfigError(f"{path}: hardware: {exc}") from None
    check = rig_check(cfg, volts=args.volts, pulse=args.pulse)
    print(format_check(check, cfg))
    return 1 if check.wrong else 0


def build_parser() -> argparse.ArgumentParser:
    from flexjoint_ros.app.cluster import add_cluster_options
    from flexjoint_ros.app.sweep import DEFAULT_K, DEFAULT_TAU, DEFAULT_UNCERTAINTY

    p = argparse.ArgumentParser(
        prog="flexjoint",
        description="UDE sliding-mode control of the Quanser rotary flexible joint (Shendge & Suryawanshi 2011).",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sp = sub.add_parser("paper", help="reproduce the paper's numeric example (Sections V-VI)")
    sp.add_argument("--out", type=Path, default=Path("out/paper"), help="output folder (default: out/paper)")
    sp.add_argument("--no-plots", action="store_true", help="write paper.json only")
    sp.add_argument("--force", action="store_true", help=FORCE_HELP)
    sp.set_defaults(func=_cmd_paper)

    ss = sub.add_parser("sweep", help="robustness map over k, tau and plant uncertainty (batched)")
    ss.add_argument("--out", type=Path, default=Path("out/sweep"), help="output folder (default: out/sweep)")
    ss.add_argument("--k", type=_floats, default=list(DEFAULT_K), help="k values, 1/s, comma-separated")
    ss.add_argument("--tau", type=_floats, default=list(DEFAULT_TAU), help="tau values, seconds, comma-separated")
    ss.add_argument(
        "--uncertainty",
        type=_floats,
        default=list(DEFAULT_UNCERTAINTY),
        help="plant uncertainty fractions, comma-separated (0.4 = 40 %%)",
    )
    ss.add_argument(
        "--plant",
        choices=["quanser", "paper"],
        default="quanser",
        help="quanser: physical model with encoders and velocity filter; paper: eq. 38, full state",
    )
    ss.add_argument("--reference", choices=["paper", "unit_dc"], default="paper", help="reference model preset")
    ss.add_argument("--sample-time", type=float, default=1e-3, help="controller sample time, s (default 0.001)")
    ss.add_argument("--duration", type=float, default=10.0, help="run length, s (default 10)")
    ss.add_argument("--voltage-limit", type=float, default=10.0, help="saturation, V; 0 turns it off")
    ss.add_argument("--counts-per-rev", type=int, default=4096, help="encoder resolution; 0 turns quantisation off")
    ss.add_argument("--quiet", action="store_true", help="no progress bar")
    ss.add_argument("--force", action="store_true", help=FORCE_HELP)
    add_cluster_options(ss)
    ss.set_defaults(func=_cmd_sweep)

    sc = sub.add_parser(
        "compare",
        help="the UDE sliding-mode law beside sliding-mode baselines and the courseware's state feedback, every law "
        "aimed at the same closed loop",
    )
    sc.add_argument("--out", type=Path, default=Path("out/compare"), help="output folder (default: out/compare)")
    sc.add_argument("--no-plots", action="store_true", help="write compare.json only")
    sc.add_argument(
        "--laws",
        type=lambda text: [v.strip() for v in text.split(",") if v.strip()],
        default=["ude_smc", "smc", "smc_bl", "state_feedback", "state_feedback_i"],
        help="the laws to compare, comma-separated (default: all five: ude_smc,smc,smc_bl,state_feedback,"
        "state_feedback_i)",
    )
    sc.add_argument(
        "--poles",
        type=_four,
        default=[20.0, 0.6, 30.0, 40.0],
        metavar="WN,ZETA,P3,P4",
        help="the closed loop every law aims at: the state feedback's poles and the matched reference model's "
        "(default: the courseware's 20,0.6,30,40)",
    )
    sc.add_argument(
        "--rig",
        choices=["paper", "courseware"],
        default="paper",
        help="the rig's parameters, the plant's and the laws' nominal model: the paper's, or the courseware's "
        "(config_srv02.m / config_rotflex.m: Jarm 1.90e-3, Beq 0.0015; docs/explanation/paper.md)",
    )
    sc.add_argument(
        "--ros",
        action="store_true",
        help="also run each law once through the nodes (lockstep, as fast as it can) and set it beside offline",
    )
    sc.add_argument("--force", action="store_true", help=FORCE_HELP)
    sc.set_defaults(func=_cmd_compare)

    from flexjoint_ros.app.run import add_run_parser

    add_run_parser(sub)

    from flexjoint_ros.app.montecarlo import add_montecarlo_parser

    add_montecarlo_parser(sub)

    sl = sub.add_parser("plot", help="figures and a summary from a recorded bag")
    sl.add_argument("bag", type=Path, help="the bag directory (with metadata.yaml)")
    sl.add_argument("--out", type=Path, default=None, help="figure folder (default: BAG_figures beside the bag)")
    sl.add_argument(
        "--namespace", default=None, help="the bench to plot, where a bag holds several (default: the only one)"
    )
    sl.add_argument("--force", action="store_true", help=FORCE_HELP)
    sl.set_defaults(func=_cmd_plot)

    sr = sub.add_parser("recover", help="rebuild a complete bag from one whose recorder was killed")
    sr.add_argument("bag", type=Path, help="the killed recording's bag directory (or its .mcap file)")
    sr.add_argument("--out", type=Path, default=None, help="new bag directory (default: BAG_recovered)")
    sr.add_argument("--force", action="store_true", help="replace an existing recovered bag at --out")
    sr.set_defaults(func=_cmd_recover)

    sk = sub.add_parser(
        "rig-check",
        help="commissioning a bench: small pulses find the three signs the hardware node needs "
        "(docs/how-to/hardware.md)",
    )
    sk.add_argument("--card", default=None, help="the board (default: the params file's hardware card_type); fake")
    sk.add_argument("--card-id", default=None, help="the board's identifier (default: the params file's card_id)")
    sk.add_argument("--params-file", type=Path, default=None, help="its hardware section (default: the shipped file)")
    sk.add_argument("--volts", type=float, default=1.0, help="the pulse, V at the DAC (default 1, at most 3)")
    sk.add_argument("--pulse", type=float, default=0.05, help="its length, s (default 0.05)")
    sk.set_defaults(func=_cmd_rig_check)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except FlexjointError as exc:
        print(f"flexjoint {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"flexjoint {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
