"""``dualarm simulate``: the seed paper's test in MuJoCo (registered by dualarm.cli).

Heavy imports (mujoco, matplotlib) happen only when the command runs.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from dualarm._names import POLICIES

__all__ = ["SIM_KEYS", "format_summary", "register", "sim_options"]

#: Keys of a config file's ``[sim]`` table (SI units) and where they go.
SIM_KEYS = {
    "hand_stiffness": ("hand", "stiffness"),
    "hand_damping": ("hand", "damping"),
    "hand_f_max": ("hand", "f_max"),
    "zeta": ("gains", "zeta"),
    "null_damping": ("gains", "null_damping"),
    "null_stiffness": ("gains", "null_stiffness"),
    "tau_home": ("gains", "tau_home"),
    "setpoint": ("gains", "setpoint"),
    "joint_damping": ("spec", "joint_damping"),
    "armature": ("spec", "armature"),
}


def register(subparsers) -> None:
    """Add the ``simulate`` command to the ``dualarm`` parser."""
    p = subparsers.add_parser(
        "simulate", help="the seed paper's test in MuJoCo: motions I, II, III",
        description="Simulate two impedance-controlled arms moved toward each other by a "
                    "tester (motions I, II, III of the seed paper), with the collision "
                    "monitor commanding the stiffness every 1 ms. Writes "
                    "DIR/motion_<M>.csv and the figures DIR/motion_<M>_*.png, and prints "
                    "a summary. Refuses to replace existing ones unless --overwrite.")
    sessions = tuple(f"{m}{k}" for m in ("I", "II", "III") for k in range(1, 5))
    p.add_argument("--motion", default="all", type=str.upper,
                   choices=("I", "II", "III", "ALL", *sessions),
                   metavar="{I,II,III,all,I1..III4}",
                   help="which motion (default all); I1..III4: the 40.5 s three-cycle "
                        "sessions from four initial poses per motion")
    p.add_argument("--policy", default=None, choices=POLICIES,
                   help="monitor policy (default: [monitor] of --config, else paper)")
    p.add_argument("--no-monitor", action="store_true",
                   help="keep K = 100 N/m whatever the monitor says (it is still logged)")
    p.add_argument("--config", metavar="FILE",
                   help="TOML system description; its [monitor] and [sim] tables apply")
    from dualarm.cli import add_preset_arg

    add_preset_arg(p, default="iiwa14")
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated seconds per motion (default: the whole motion)")
    p.add_argument("--out", default="runs", metavar="DIR", help="output directory (runs/)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace this run's files already in DIR (motion_<M>.csv and "
                        "motion_<M>_*.png); without it they are never overwritten")
    p.add_argument("--geometry", choices=("capsules", "meshes"), default=None,
                   help="MuJoCo contact geometry: the arms' collision meshes (convex hulls; "
                        "the default when the arms have meshes, e.g. the iiwa14 preset) or "
                        "the key-segment capsules (the default for DH arms, e.g. --preset "
                        "paper)")
    p.add_argument("--tester", choices=("scripted", "person"), default="scripted",
                   help="scripted hand (60 N, pushes whatever it feels; default) or a "
                        "person (32 N, backs off when the arm stiffens)")
    p.add_argument("--force-limit", type=float, metavar="N",
                   help="the tester's force limit, N (default 60 scripted, 32 person)")
    p.add_argument("--approach-time", type=float, metavar="S",
                   help="duration of the push, s (default 5.5; the campaign's fast: 0.6)")
    p.add_argument("--offset-scale", type=float, default=1.0, metavar="K",
                   help="hand offsets times K (e.g. 3: the force limit bounds the push)")
    p.add_argument("--no-figures", action="store_true", help="write the logs only")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)


def sim_options(section: dict) -> dict:
    """Keyword arguments of :func:`dualarm.sim.run.simulate` from a ``[sim]`` table."""
    from dualarm.sim.controller import ImpedanceGains
    from dualarm.sim.model import ModelSpec
    from dualarm.sim.tester import HandParams

    unknown = sorted(set(section) - set(SIM_KEYS))
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} in [sim]; expected some of "
                         f"{sorted(SIM_KEYS)}")
    groups: dict[str, dict] = {"hand": {}, "gains": {}, "spec": {}}
    for key, value in section.items():
        group, name = SIM_KEYS[key]
        if name != "setpoint" and (isinstance(value, bool)
                                   or not isinstance(value, (int, float))):
            raise ValueError(f"[sim] {key} must be a number, got {value!r}")
        groups[group][name] = value if name == "setpoint" else float(value)
    out = {}
    if groups["hand"]:
        out["hand"] = HandParams(**groups["hand"])
    if groups["gains"]:
        out["gains"] = ImpedanceGains(**groups["gains"])
    if groups["spec"]:
        out["spec"] = ModelSpec(**groups["spec"])
    return out


def _f(v: float, fmt: str) -> str:
    return "-" if not math.isfinite(v) else format(v, fmt)


def format_summary(rows: list[dict]) -> str:
    """A Markdown table of :meth:`SimResult.summary` rows.

    The last two columns state the MuJoCo contact geometry ("meshes": the convex hulls of
    the links' collision meshes; "capsules": the key-segment capsules) and, for meshes, the
    smallest hull-to-hull gap of the run (m) and the links there ("-" for capsules)."""
    head = ("| motion | monitor | dc start (m) | min dc (m) | at t (s) | closest pair | "
            "max F left (N) | max F right (N) | detections | first detection (s) | "
            "F left / right then (N) | arms touch (MuJoCo) | geometry | min gap (m) |")
    sep = "|" + "---|" * 14
    lines = [head, sep]
    for r in rows:
        touch = (f"yes, from {r['first_contact']:.2f} s ({r['contact_pairs']})"
                 if r["contact"] else "no")
        lines.append(
            f"| {r['motion']} | {r['monitor']} ({r['policy']}) | {r['dc_start']:.3f} | "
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


def _cmd_simulate(args: argparse.Namespace) -> int:
    from dualarm.cli import CLIError, load_system_arg, preset_arg

    try:
        import mujoco  # noqa: F401
    except ImportError:
        raise CLIError('MuJoCo is not installed: pip install "dualarm[sim]"') from None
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
        opts = sim_options(cfg.sections.get("sim", {}))
    except (TypeError, ValueError) as exc:
        raise CLIError(f"{args.config}: {exc}") from exc
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise CLIError(f"--duration must be > 0 s, got {args.duration}")
    if args.force_limit is not None and not (args.force_limit > 0):
        raise CLIError(f"--force-limit must be > 0 N, got {args.force_limit}")
    from dualarm.sim.motions import get_motion
    from dualarm.sim.tester import HandParams

    if args.tester == "person" or args.force_limit is not None:
        base = opts.get("hand", HandParams())
        fl = args.force_limit if args.force_limit is not None else (
            32.0 if args.tester == "person" else base.f_max)
        opts["hand"] = base.with_(f_max=fl, react=args.tester == "person")
    names = list(MOTIONS) if args.motion == "ALL" else [args.motion]
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"cannot create {out}: {exc.strerror}") from exc
    existing = [f for name in names for f in _outputs(out, name, figures=not args.no_figures)]
    if existing and not args.overwrite:
        more = f" and {len(existing) - 3} more" if len(existing) > 3 else ""
        raise CLIError(f"{', '.join(str(f) for f in existing[:3])}{more} already exist (a run "
                       "is never overwritten): choose another --out DIR or pass --overwrite")
    write_figures = write_run_figures = None
    if not args.no_figures:
        try:
            from dualarm.plots import write_figures
            from dualarm.sim.figures import write_run_figures
        except ImportError as exc:
            print(f"dualarm simulate: no figures ({exc}); logs only", file=sys.stderr)
    rows = []
    src = args.config or f"preset {preset_arg(args) or 'paper'}"
    print(f"system: {src}; MuJoCo contact geometry: {geometry}; policy {policy.kind}"
          f"{' (not applied: --no-monitor)' if args.no_monitor else ''}")
    for name in names:
        csv = out / f"motion_{name}.csv"
        try:
            mo = get_motion(name, system=cfg.system)
            if args.approach_time is not None or args.offset_scale != 1.0:
                mo = mo.variant(approach_time=args.approach_time, scale=args.offset_scale)
            res = simulate(cfg.system, mo, policy, monitor=not args.no_monitor,
                           duration=args.duration, progress=not args.quiet, log_path=csv,
                           geometry=geometry, **opts)
        except ValueError as exc:
            raise CLIError(f"motion {name}: {exc}") from exc
        files = [csv]
        if write_figures is not None:
            label = f"motion {name}" + ("" if not args.no_monitor else " (no monitor)")
            files += write_figures(res.log, out, system=cfg.system, title=label,
                                   prefix=f"motion_{name}_")
            files += write_run_figures(res.log, cfg.system, out, prefix=f"motion_{name}_",
                                       title=f"{label}, {policy.kind}")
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
