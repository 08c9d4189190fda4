"""``dualarm simulate``: the paper's test in MuJoCo (registered by dualarm.cli).

Heavy imports (mujoco, matplotlib) happen only when the command runs.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

__all__ = ["format_summary", "register"]



_SESSIONS = tuple(f"{m}{k}" for m in ("I", "II", "III") for k in range(1, 5))


def _motion_arg(text: str) -> str:
    """--motion: I, II, III, all (any case) or a session I1..III4; upper-cased."""
    v = text.strip().upper()
    if v not in ("I", "II", "III", "ALL", *_SESSIONS):
        raise argparse.ArgumentTypeError(f"expected I, II, III, all or a session I1..III4, "
                                         f"got {text!r}")
    return v


def register(subparsers) -> None:
    """Add the ``simulate`` command to the ``dualarm`` parser."""
    p = subparsers.add_parser(
        "simulate", help="the paper's test in MuJoCo: motions I, II, III",
        description="Simulate two impedance-controlled arms moved toward each other by a "
                    "tester (motions I, II, III of the paper), with the collision "
                    "monitor commanding the stiffness every 1 ms. Writes "
                    "DIR/motion_<M>.csv and the figures DIR/motion_<M>_*.png, and prints "
                    "a summary. Refuses to replace existing ones unless --overwrite.")
    p.add_argument("--motion", default="ALL", type=_motion_arg,
                   metavar="{I,II,III,all,I1..III4}",
                   help="which motion (default all); I1..III4: the 40.5 s three-cycle "
                        "sessions from four initial poses per motion")
    from dualarm.cli._common import add_figures_arg, add_overwrite_arg, add_system_args

    add_system_args(p, policy=True,
                    config_help="TOML system description; its [monitor] and [sim] tables "
                                "apply",
                    policy_help="monitor policy (default: [monitor] of --config, else paper)")
    p.add_argument("--no-monitor", action="store_true",
                   help="keep K = 100 N/m whatever the monitor says (it is still logged)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated seconds per motion (default: the whole motion)")
    p.add_argument("--out", default="runs", metavar="DIR", help="output directory (runs/)")
    add_overwrite_arg(p, help="replace this run's files already in DIR (motion_<M>.csv and "
                              "motion_<M>_*.png); without it they are never overwritten")
    p.add_argument("--geometry", choices=("capsules", "meshes", "links"), default=None,
                   help="MuJoCo contact geometry: the arms' collision meshes (convex hulls; "
                        "the default when the arms have meshes, e.g. --preset iiwa14), the "
                        "per-link model's shapes (the default for a per-link system with DH "
                        "arms, e.g. --preset iiwa7-links; for a key-segment system those of "
                        "the per-link preset of the same arms) or the key-segment capsules "
                        "(the default for other DH arms, e.g. the default preset "
                        "iiwa7-covered)")
    p.add_argument("--tester", choices=("scripted", "person"), default="scripted",
                   help="scripted hand (60 N, pushes whatever it feels; default) or a "
                        "person (32 N, backs off when the arm stiffens)")
    p.add_argument("--force-limit", type=float, metavar="N",
                   help="the tester's force limit, N, inf: unbounded (default: [sim] "
                        "hand_f_max of --config, else 60 scripted, 32 person)")
    p.add_argument("--approach-time", type=float, metavar="S",
                   help="duration of the push, s (default 5.5; the campaign's fast: 0.6)")
    p.add_argument("--offset-scale", type=float, default=1.0, metavar="K",
                   help="hand offsets times K (e.g. 3: the force limit bounds the push)")
    add_figures_arg(p, help="write the logs only")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)
    _register_campaign(subparsers)




def _f(v: float, fmt: str) -> str:
    return "-" if not math.isfinite(v) else format(v, fmt)


def format_summary(rows: list[dict]) -> str:
    """A Markdown table of :meth:`SimResult.summary` rows.

    The last two columns state the MuJoCo contact geometry ("meshes": the convex hulls of
    the links' collision meshes; "links": the per-link model's shapes; "capsules": the
    key-segment capsules) and, for meshes and links, the smallest gap between those shapes
    over the run (m) and the links there ("-" for capsules)."""
    head = ("| motion | monitor | dc start (m) | min dc (m) | at t (s) | closest pair | "
            "max F left (N) | max F right (N) | detections | first detection (s) | "
            "F left / right then (N) | arms touch (MuJoCo) | geometry | min gap (m) |")
    sep = "|" + "---|" * 14
    lines = [head, sep]
    for r in rows:
        touch = (f"yes, from {r['first_contact']:.2f} s ({r['contact_pairs']})"
                 if r["contact"] else "no")
        mon = r["monitor"] + (f" ({r['policy']})" if r["monitor"] == "on" else "")
        lines.append(
            f"| {r['motion']} | {mon} | {r['dc_start']:.3f} | "
            f"{r['dc_min']:.3f} | {r['t_dc_min']:.2f} | {r['pair_at_min']} | "
            f"{r['force_left_max']:.1f} | {r['force_right_max']:.1f} | {r['detections']} | "
            f"{_f(r['first_detection'], '.2f')} | {_f(r['force_left_at_detection'], '.1f')} / "
            f"{_f(r['force_right_at_detection'], '.1f')} | {touch} | "
            f"{r.get('geometry', 'capsules')} | "
            f"{_f(r.get('min_geom_distance', math.nan), '.3f')}"
            f"{' (' + r['min_geom_pair'] + ')' if r.get('min_geom_pair') else ''} |")
    return "\n".join(lines)


def _outputs(out: Path, name: str, *, figures: bool) -> list[Path]:
    """The files of motion ``name`` already in ``out``: its log and (``figures``) every
    ``motion_<name>_*.png``."""
    found = [out / f"motion_{name}.csv"] if (out / f"motion_{name}.csv").exists() else []
    return found + (sorted(out.glob(f"motion_{name}_*.png")) if figures else [])


#: Parameters of the simulation and the flags of ``dualarm simulate`` that set them.
_SIM_FLAGS = {"approach_time": "--approach-time", "scale": "--offset-scale",
              "duration": "--duration", "geometry": "--geometry", "f_max": "--force-limit"}


def _cmd_simulate(args: argparse.Namespace) -> int:
    from dualarm.cli._common import (
        CLIError,
        check_out_dir,
        load_system_arg,
        need,
        preset_arg,
        refuse_existing,
        user_error,
    )

    need("mujoco", extra="sim", what="dualarm simulate", package="MuJoCo")
    from dualarm.monitor import StiffnessPolicy
    from dualarm.sim.model import default_geometry
    from dualarm.sim.motions import MOTIONS
    from dualarm.sim.run import simulate

    cfg = load_system_arg(args.config, preset=preset_arg(args))
    geometry = args.geometry or default_geometry(cfg.system)
    try:
        policy = StiffnessPolicy.from_dict(cfg.sections.get("monitor", {}))
        if args.policy is not None:
            policy = StiffnessPolicy(**{**policy.__dict__, "kind": args.policy})
        from dualarm.sim.options import sim_options

        opts = sim_options(cfg.sections.get("sim", {}))
    except (TypeError, ValueError) as exc:
        raise CLIError(f"{args.config}: {exc}") from exc
    for flag, v, unit in (("--duration", args.duration, "s"),
                          ("--approach-time", args.approach_time, "s"),
                          ("--offset-scale", args.offset_scale, "")):
        if v is not None and not (v > 0 and math.isfinite(v)):
            raise CLIError(f"{flag} must be a finite number > 0{' ' + unit if unit else ''}, "
                           f"got {v}")
    if args.force_limit is not None and not args.force_limit > 0:   # inf: unbounded
        raise CLIError(f"--force-limit must be a number > 0 N (inf: unbounded, as "
                       f"[sim] hand_f_max), got {args.force_limit}")
    from dualarm.sim.motions import get_motion
    from dualarm.sim.tester import HandParams

    if args.tester == "person" or args.force_limit is not None:
        base = opts.get("hand", HandParams())
        # --force-limit, else [sim] hand_f_max of --config, else the tester's default
        given = "hand_f_max" in cfg.sections.get("sim", {})
        fl = args.force_limit if args.force_limit is not None else (
            32.0 if args.tester == "person" and not given else base.f_max)
        opts["hand"] = base.with_(f_max=fl, react=args.tester == "person")
    names = list(MOTIONS) if args.motion == "ALL" else [args.motion]
    out = check_out_dir(args.out)
    refuse_existing([f for name in names for f in _outputs(out, name,
                                                           figures=not args.no_figures)],
                    overwrite=args.overwrite, noun="a run")
    write_figures = write_run_figures = None
    if not args.no_figures:
        try:
            from dualarm.plots import write_figures
            from dualarm.sim.figures import write_run_figures
        except ImportError as exc:
            print(f"dualarm simulate: no figures ({exc}); logs only", file=sys.stderr)
    rows = []
    src = args.config or f"preset {cfg.preset}"
    from dualarm.distance.shoulders import skipped_text

    skipped = skipped_text(cfg.system)
    hand = opts.get("hand", HandParams())   # the tester: what the result holds for
    tester = (f"tester {'person (reacts)' if hand.react else 'scripted'}, force limit "
              f"{hand.f_max:g} N")
    print(f"system: {src}; MuJoCo contact geometry: {geometry}; policy {policy.kind}"
          f"{' (not applied: --no-monitor)' if args.no_monitor else ''}; {tester}"
          f"{f'; the system {skipped}' if skipped else ''}")
    for name in names:
        csv = out / f"motion_{name}.csv"
        try:
            mo = get_motion(name, system=cfg.system)
            if args.approach_time is not None or args.offset_scale != 1.0:
                mo = mo.variant(approach_time=args.approach_time, scale=args.offset_scale)
            res = simulate(cfg.system, mo, policy, monitor=not args.no_monitor,
                           duration=args.duration, progress=not args.quiet, log_path=csv,
                           overwrite=args.overwrite, geometry=geometry, **opts)
        except ValueError as exc:
            raise user_error(exc, _SIM_FLAGS, prefix=f"motion {name}: ") from exc
        files = [csv]
        if write_figures is not None:
            label = (f"motion {name}, {Path(args.config).name if args.config else cfg.preset}"
                     + ("" if not args.no_monitor else " (no monitor)"))
            files += write_figures(res.log, out, system=cfg.system, title=label,
                                   prefix=f"motion_{name}_")
            files += write_run_figures(res.log, cfg.system, out, prefix=f"motion_{name}_",
                                       title=f"{label}, policy {policy.kind}")
        s = res.summary()
        rows.append(s)
        touch = (f"YES from t = {s['first_contact']:.3f} s ({s['contact_pairs']})"
                 if s["contact"] else "no")
        print(f"motion {name:>3}: min dc = {s['dc_min']:.3f} m at t = {s['t_dc_min']:.2f} s "
              f"({s['pair_at_min']}), max |F| left {s['force_left_max']:.1f} N, right "
              f"{s['force_right_max']:.1f} N, detections {s['detections']}, "
              f"arms ({geometry}) touch in MuJoCo: {touch}   [{res.wall_time:.1f} s]")
        for f in files:
            print(f"    wrote {f}")
    print()
    print(format_summary(rows))
    return 0


def _register_campaign(subparsers) -> None:
    """Add the ``campaign`` command to the ``dualarm`` parser."""
    p = subparsers.add_parser(
        "campaign", help="every monitor policy against every push, in the simulation",
        description="Simulate motions I, II, III x tester force limits 32, 60, 150, 300 N x "
                    "approach nominal/fast x policies none, paper, hysteresis, smooth, "
                    "speed-aware, repulsion, combined, in parallel. Writes "
                    "DIR/campaign.csv, DIR/campaign.md and DIR/campaign.png.")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes (default: the CPU count)")
    p.add_argument("--quick", action="store_true",
                   help="a 3-run subset (motion III, 150 N, fast; none/paper/combined)")
    from dualarm.cli._common import add_figures_arg, add_overwrite_arg
    from dualarm.geometry.presets import DEFAULT_PRESET, PRESETS

    p.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET,
                   help=f"system of every run (default {DEFAULT_PRESET}, capsule contacts; "
                        "iiwa14: two LBR iiwa 14 with radii fitted to their meshes, mesh "
                        "contacts)")
    p.add_argument("--geometry", choices=("capsules", "meshes", "links"), default=None,
                   help="contact geometry of the MuJoCo model (default: meshes when the "
                        "preset's arms have them, else the per-link shapes for a per-link "
                        "preset, else capsules; links on a key-segment preset: the shapes of "
                        "the per-link preset of the same arms, e.g. iiwa7-links for "
                        "iiwa7-covered)")
    p.add_argument("--threshold", type=float, default=None, metavar="M",
                   help="df of every run, m (default: the preset's, 0.2; refused when the "
                        "preset leaves out a pair not proven farther apart, e.g. iiwa7-links "
                        "above 0.234)")
    p.add_argument("--tester", choices=("person", "scripted"), default="person",
                   help="person: backs off when the arm stiffens (default); scripted: "
                        "pushes at its force limit whatever it feels")
    p.add_argument("--motions", metavar="M,...", help="subset of motions, e.g. II,III")
    p.add_argument("--forces", metavar="N,...", help="subset of force limits, e.g. 150,300")
    p.add_argument("--approaches", metavar="A,...", help="subset: nominal,fast")
    add_figures_arg(p, help="no campaign.png")
    add_overwrite_arg(p, help="replace campaign.csv, campaign.md and campaign.png in DIR if "
                              "they exist (without it they are never overwritten)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=_cmd_campaign)


def _campaign_grid(args: argparse.Namespace):
    """The grid of ``--quick`` narrowed by ``--motions``, ``--forces``, ``--approaches``."""
    from dualarm.cli._common import CLIError
    from dualarm.sim.campaign import APPROACH_TIMES, GRID, QUICK_GRID, Grid

    sub = {}
    if args.motions:
        sub["motions"] = tuple(m.strip().upper() for m in args.motions.split(","))
        bad = set(sub["motions"]) - set(GRID.motions)
        if bad:
            raise CLIError(f"--motions: unknown {sorted(bad)}; expected some of I,II,III")
    if args.forces:
        try:
            sub["forces"] = tuple(float(f) for f in args.forces.split(","))
        except ValueError:
            raise CLIError(f"--forces: expected numbers, got {args.forces!r}") from None
        if not all(f > 0 and math.isfinite(f) for f in sub["forces"]):
            raise CLIError("--forces must be > 0 N")
    if args.approaches:
        sub["approaches"] = tuple(a.strip() for a in args.approaches.split(","))
        bad = set(sub["approaches"]) - set(APPROACH_TIMES)
        if bad:
            raise CLIError(f"--approaches: unknown {sorted(bad)}; expected nominal,fast")
    grid = QUICK_GRID if args.quick else GRID
    return Grid(**{**grid.__dict__, **sub}) if sub else grid


def _cmd_campaign(args: argparse.Namespace) -> int:
    from dualarm.cli._common import CLIError, check_out_dir, need, refuse_existing
    from dualarm.sim.campaign import format_campaign, run_campaign

    need("mujoco", extra="sim", what="dualarm campaign", package="MuJoCo")
    if args.jobs is not None and args.jobs < 1:
        raise CLIError(f"--jobs must be >= 1, got {args.jobs}")
    if args.threshold is not None and not 0.02 <= args.threshold <= 1.0:
        raise CLIError(f"--threshold must be within 0.02..1 m, got {args.threshold}")
    check_out_dir(args.out)
    refuse_existing([Path(args.out) / n for n in ("campaign.csv", "campaign.md")
                     + (() if args.no_figures else ("campaign.png",))],
                    overwrite=args.overwrite, noun="a campaign")
    grid = _campaign_grid(args)
    try:
        from dualarm.distance.shoulders import skipped_text
        from dualarm.sim.campaign import campaign_system

        try:
            skipped = skipped_text(campaign_system(args.preset, args.threshold))
        except ValueError as exc:   # the preset's skipped pairs do not allow this df
            if args.threshold is None or "skip_pairs" not in str(exc):
                raise
            raise CLIError(f"--threshold {args.threshold:g} m is above what the preset "
                           f"{args.preset} allows: {exc}; give a lower --threshold") from None
        if skipped:
            print(f"dualarm campaign: the system {skipped}", file=sys.stderr, flush=True)
        rows = run_campaign(args.out, grid, jobs=args.jobs, geometry=args.geometry,
                            tester=args.tester, preset=args.preset, threshold=args.threshold,
                            progress=not args.quiet, figure=not args.no_figures,
                            overwrite=args.overwrite)
    except FileExistsError as exc:
        raise CLIError(str(exc)) from exc
    except OSError as exc:
        raise CLIError(f"cannot write to {args.out}: {exc.strerror}") from exc
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    print(format_campaign(rows))
    print(f"wrote {Path(args.out) / 'campaign.csv'}, campaign.md"
          + ("" if args.no_figures else ", campaign.png"))
    return 0
