"""``dualarm distance`` and ``dualarm config``: one configuration, the system in effect."""

from __future__ import annotations

import argparse
import json
import sys

from dualarm.cli._common import (
    CLIError,
    add_system_args,
    check_limits_arg,
    load_system_arg,
    pair_code,
    parse_joints,
)
from dualarm.cli._system import system_summary


def _cmd_distance(args: argparse.Namespace) -> int:
    cfg = load_system_arg(args.config, preset=args.preset)
    system = cfg.system
    ql = parse_joints(args.left, "--left", degrees=args.degrees, n=system.left.n_joints)
    qr = parse_joints(args.right, "--right", degrees=args.degrees, n=system.right.n_joints)
    if not args.no_check_limits:
        for flag, arm, q in (("--left", system.left, ql), ("--right", system.right, qr)):
            check_limits_arg(q, arm.lower, arm.upper, flag, degrees=args.degrees)
    try:
        res = system.min_distance(ql, qr, method=args.method, m=args.parts[0],
                                  n=args.parts[1], check_limits=not args.no_check_limits)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    below = bool(res.below_threshold)
    head, _, digest = system_summary(args, cfg)
    if args.json:
        out = {"system": head, "system_sha256": digest,
               "d": float(res.distance), "dc": float(res.clearance),
               "threshold": system.threshold, "below_threshold": below,
               "pair": [int(v) for v in res.pair], "pair_name": pair_code(*res.pair),
               "model": system.model,
               "left_point": [float(v) for v in res.left_point],
               "right_point": [float(v) for v in res.right_point],
               "method": args.method, "units": "m"}
        if system.model == "per-link":
            i, j = (int(v) for v in res.elements)
            out["links"] = [i, j]
            out["link_pair"] = f"{system.element_names[0][i]}-{system.element_names[1][j]}'"
        print(json.dumps(out, ensure_ascii=False))
        return 0

    def vec(p):
        return "[" + ", ".join(f"{v:+.4f}" for v in p) + "] m"
    verdict = "BELOW THRESHOLD (detection: stiffen)" if below else "above threshold"
    print(f"system       : {head}")
    if system.model == "per-link":
        i, j = (int(v) for v in res.elements)
        print(f"d  = {float(res.distance):.4f} m   distance between the closest pair's cores "
              f"({args.method})")
        print(f"dc = {float(res.clearance):.4f} m   lower bound of the links' distance; df = "
              f"{system.threshold:.4f} m: {verdict}")
        print(f"closest pair : {system.element_names[0][i]}-{system.element_names[1][j]}' "
              f"(key segments {pair_code(*res.pair)})")
    else:
        print(f"d  = {float(res.distance):.4f} m   centre-line distance ({args.method})")
        print(f"dc = {float(res.clearance):.4f} m   d - r_i - r_j; df = "
              f"{system.threshold:.4f} m: {verdict}")
        print(f"closest pair : {pair_code(*res.pair)}")
    print(f"left witness : {vec(res.left_point)}  (O_base)")
    print(f"right witness: {vec(res.right_point)}  (O_base)")
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    from dualarm import kernel_info
    from dualarm.config import config_to_toml

    cfg = load_system_arg(args.config, preset=args.preset)
    info = kernel_info()
    batch = "ahead-of-time" if info["batch"] == "aot" else "JIT (numba)"
    policy = "ahead-of-time" if info["policy"] == "aot" else "JIT (numba)"
    # the machine's state on stderr: stdout is the description alone, to save as a file
    print(f"# kernel of one configuration: {info['detail']}; batches: {batch}; "
          f"policy loop and CSV formatter: {policy}", file=sys.stderr)
    sys.stdout.write(config_to_toml(cfg))
    return 0


def _parts(text: str) -> tuple[int, int]:
    try:
        m, n = (int(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected M,N (two integers), got {text!r}") from exc
    if m < 1 or n < 1:
        raise argparse.ArgumentTypeError(f"M and N must be >= 1, got {text!r}")
    return m, n


def register(subparsers) -> None:
    """Add ``distance`` and ``config`` to the ``dualarm`` command line."""
    d = subparsers.add_parser(
        "distance", help="minimum distance between the two arms at one pose",
        description="Minimum distance d, clearance dc = d - r_i - r_j, the closest pair and the "
                    "witness points for one configuration.")
    d.add_argument("--left", required=True, metavar="Q1,..,Q7",
                   help="left joint angles 1..7, comma-separated (rad unless --degrees)")
    d.add_argument("--right", required=True, metavar="Q1,..,Q7",
                   help="right joint angles 1..7, comma-separated (rad unless --degrees)")
    d.add_argument("--degrees", action="store_true", help="angles are in degrees (default rad)")
    add_system_args(d, config_help="TOML system description (default: --preset)")
    d.add_argument("--json", action="store_true",
                   help="print the result as one JSON object on stdout")
    d.add_argument("--method", choices=("exact", "sampled"), default="exact",
                   help="exact segment-segment distance (default) or the paper's sampling "
                        "of each segment into --parts points")
    d.add_argument("--parts", type=_parts, default=(100, 100), metavar="M,N",
                   help="parts per segment for --method sampled (default 100,100)")
    d.add_argument("--no-check-limits", action="store_true",
                   help="accept joint angles outside the limits")
    d.set_defaults(func=_cmd_distance)

    c = subparsers.add_parser(
        "config", help="print the system description in effect (TOML), every section, "
                       "defaults included",
        description="Print the system description in effect as TOML that --config reads "
                    "back: the preset, overridden by --config, with every [monitor], "
                    "[service] and [sim] key (defaults included), on stdout; which kernels "
                    "this install runs, on stderr.")
    c.add_argument("--show", action="store_true", help="print it (the default action)")
    add_system_args(c, config_help="TOML file that overrides the preset")
    c.set_defaults(func=_cmd_config)
