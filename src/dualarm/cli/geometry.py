"""``dualarm fit`` and ``dualarm validate`` (registered by dualarm.cli).

    dualarm fit URDF --base-link L --tip-link L [--config FILE | --preset P] --out FILE
                [--overwrite] [--model per-link|key-segments] [--hulls all|fixed|none]
                [--hull-vertices N] [--refine-band M] [--skip-pairs none|shoulders|L:R,...]
                [--handle LENGTH,RADIUS]
    dualarm validate [--config FILE | --preset P] [--urdf URDF --base-link L --tip-link L]
                     [--samples N | --log FILE] [--seed S] [--out DIR [--overwrite]]

Heavy imports (yourdfpy, trimesh, scipy, coal, matplotlib) happen only when a command runs.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from dualarm._files import write_text

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the ``fit`` and ``validate`` commands to the ``dualarm`` parser."""
    from dualarm.cli._common import add_overwrite_arg, add_system_args

    f = subparsers.add_parser(
        "fit", help="a distance model fitted to a URDF's collision meshes -> a system TOML",
        description="Fit the distance model to the arms' collision meshes so that it "
                    "contains them for every joint configuration in the limits "
                    "(docs/concepts/geometry.md), and write a complete system description. "
                    "key-segments: one radius per key segment; per-link: one capsule per "
                    "link fixed in the link's frame, and a convex polytope per link for the "
                    "pairs refined near df.")
    f.add_argument("urdf", metavar="URDF", help="the robot description (expanded URDF)")
    _chain_args(f, required=True)
    add_system_args(f, config_help="mounting, threshold and [monitor]/[service]/[sim] from "
                                   "this file")
    f.add_argument("--out", required=True, metavar="FILE", help="system TOML to write")
    add_overwrite_arg(f, help="replace --out if it exists (without it, it is never "
                              "overwritten)", aliases=("--force",))
    f.add_argument("--model", choices=("key-segments", "per-link"), default="per-link",
                   help="the distance model (default per-link: it validates tighter on "
                        "every robot measured, docs/concepts/geometry.md, \"Which model\")")
    f.add_argument("--step-deg", type=float, default=0.25, metavar="DEG",
                   help="key-segments: joint sampling step for links that turn about a joint "
                        "(0.25)")
    f.add_argument("--hulls", choices=("all", "fixed", "none"), default="all",
                   help="per-link: which links get a polytope: all (default), fixed (those "
                        "fixed to the base), none (capsules only)")
    f.add_argument("--hull-vertices", type=int, default=64, metavar="N",
                   help="per-link: most vertices of a link's polytope (default 64)")
    f.add_argument("--refine-band", default="0.1", metavar="M",
                   help="per-link: refine a pair with its polytopes when its capsule "
                        "clearance is below df + M (m, default 0.1; inf: always)")
    f.add_argument("--skip-pairs", default="none", metavar="PAIRS",
                   help="per-link: link pairs the monitor leaves out besides the two bases: "
                        "none (default), shoulders (the pairs only the joints about AB and "
                        "A'B' move; fit prints their smallest distance over the limits), or "
                        "LEFT:RIGHT,... link names")
    f.add_argument("--handle", metavar="LENGTH,RADIUS",
                   help="per-link: add a link 'handle' to each arm, a capsule (no polytope, no "
                        "mesh: a model choice) on the tip link's z axis from its origin to "
                        "LENGTH beyond it, of RADIUS (m), e.g. 0.074,0.099 on the LBR "
                        "iiwa 7's lbr_link_ee: the region of the iiwa7-links handle")
    f.set_defaults(func=_cmd_fit)

    v = subparsers.add_parser(
        "validate", help="the model's dc against exact mesh distances (coal)",
        description="Compare dc with the exact distance between the two arms' collision "
                    "meshes (coal, non-convex BVH) on random in-limit configurations or on "
                    "every row of a log. Exit 1 if dc ever over-estimated the distance.")
    add_system_args(v, config_help="system TOML (e.g. from dualarm fit)")
    v.add_argument("--urdf", metavar="URDF",
                   help="the collision meshes of both arms: on the system's own arms when "
                        "the URDF's chain has their kinematics (dc is then the monitor's); "
                        "for another robot, the system's radii, pairs, mounting and df on "
                        "the URDF's chain and key points (a per-link model only on its own "
                        "robot)")
    _chain_args(v, required=False)
    g = v.add_mutually_exclusive_group()
    g.add_argument("--samples", type=int, metavar="N",
                   help="random in-limit configurations (default 1000)")
    g.add_argument("--log", metavar="FILE", help="every row of this log (CSV or Parquet)")
    v.add_argument("--seed", type=int, default=0, help="RNG seed (default 0)")
    v.add_argument("--out", metavar="DIR", help="write validate.png and validate.md here")
    add_overwrite_arg(v, help="replace validate.md and validate.png in --out if they exist "
                              "(without it they are never overwritten)")
    v.set_defaults(func=_cmd_validate)


def _chain_args(p, *, required: bool) -> None:
    p.add_argument("--base-link", required=required, metavar="L", help="first link of the chain")
    p.add_argument("--tip-link", required=required, metavar="L", help="last link of the chain")
    p.add_argument("--package-dir", action="append", default=[], metavar="DIR",
                   help="where package:// mesh paths are looked up (repeatable)")
    p.add_argument("--key-links", metavar="A,B,C,D,E",
                   help="5 link names: key points A..E at those links' origins (default: "
                        "where consecutive joint axes meet, docs/concepts/model.md)")


#: The library's parameter names of a URDF chain and the flags that set them.
_CHAIN_FLAGS = {"key_links": "--key-links", "base_link": "--base-link",
                "tip_link": "--tip-link", "package_dirs": "--package-dir"}


def _load_arms(args):
    from dualarm.cli._common import CLIError, need, user_error
    from dualarm.model.arm import Arm

    for module in ("trimesh", "yourdfpy"):
        need(module, extra="urdf", what="URDF files", plural=True)
    key_links = None
    if args.key_links:
        key_links = [k.strip() for k in args.key_links.split(",")]
        if len(key_links) != 5 or not all(key_links):
            raise CLIError(f"--key-links needs 5 comma-separated link names, got "
                           f"{args.key_links!r}")
    # absolute paths: the file `fit` writes reads back from any folder (a relative path in
    # it is taken from the file's own folder)
    urdf = os.path.abspath(args.urdf)
    package_dirs = tuple(os.path.abspath(d) for d in args.package_dir)
    arms = []
    for side in ("left", "right"):
        try:
            arms.append(Arm.from_urdf(urdf, args.base_link, args.tip_link,
                                      key_links=key_links, package_dirs=package_dirs,
                                      name=side))
        except (ValueError, OSError) as exc:
            raise user_error(exc, _CHAIN_FLAGS) from exc
    return arms


def _refine_band(text: str) -> float:
    from dualarm.cli._common import CLIError

    try:
        v = float(text)
    except ValueError:
        raise CLIError(f"--refine-band must be a number of metres or inf, got {text!r}") \
            from None
    if not v >= 0:
        raise CLIError(f"--refine-band must be >= 0 (m), got {text}")
    return v


def _skip_pairs(text: str):
    """``--skip-pairs``: () for none, "shoulders", or a tuple of (left, right) names."""
    from dualarm.cli._common import CLIError

    text = text.strip()
    if text in ("", "none"):
        return ()
    if text == "shoulders":
        return "shoulders"
    out = []
    for item in text.split(","):
        a, sep, b = item.strip().partition(":")
        if not sep or not a.strip() or not b.strip():
            raise CLIError(f"--skip-pairs: expected none, shoulders or LEFT:RIGHT,... link "
                           f"names, got {item.strip()!r}")
        out.append((a.strip(), b.strip()))
    return tuple(out)


def _handle(text: str) -> tuple[float, float]:
    """``--handle LENGTH,RADIUS``: two finite numbers > 0 (m)."""
    from dualarm.cli._common import CLIError

    parts = text.split(",")
    try:
        length, radius = (float(v) for v in parts)
    except ValueError:
        raise CLIError(f"--handle: expected LENGTH,RADIUS (two numbers, m), got {text!r}") \
            from None
    if not (math.isfinite(length) and length > 0 and math.isfinite(radius) and radius > 0):
        raise CLIError(f"--handle: LENGTH and RADIUS must be finite numbers > 0 (m), got "
                       f"{text!r}")
    return length, radius


def _command(words: list[str], args: argparse.Namespace, dests: tuple[str, ...]) -> str:
    """``words`` and then ``--flag value`` for each option of ``dests`` that is set (its
    flag is the dest's name with dashes; every ``--package-dir`` repeated), shell-quoted:
    the command line of a run, for the files it writes."""
    import shlex

    words = list(words)
    for dest in dests:
        value = getattr(args, dest)
        for v in (value if dest == "package_dir" else [value]):
            if v is not None and v != "":
                words += ["--" + dest.replace("_", "-"), str(v)]
    return " ".join(shlex.quote(str(w)) for w in words)


_CHAIN_DESTS = ("base_link", "tip_link", "package_dir", "key_links", "config", "preset")


def _fit_command(args: argparse.Namespace) -> str:
    """The ``dualarm fit`` command that writes the same file (for its header comment)."""
    model = (("hulls", "hull_vertices", "refine_band", "skip_pairs", "handle")
             if args.model == "per-link" else ("step_deg",))
    return _command(["dualarm", "fit", args.urdf], args,
                    (*_CHAIN_DESTS, "model", *model)) + " --out FILE"


def _cmd_fit(args: argparse.Namespace) -> int:
    from dualarm.cli._common import CLIError, load_system_arg, refuse_existing, user_error
    from dualarm.config import Config, config_to_toml, load_config
    from dualarm.geometry.fit import fit_system, format_fit_table

    out = Path(args.out)
    if out.is_dir():
        raise CLIError(f"--out {out}: is a directory, expected a file (the system "
                       "description to write)")
    refuse_existing([out], overwrite=args.overwrite, noun="a system description",
                    hint="choose another --out")
    if not (args.step_deg > 0 and math.isfinite(args.step_deg)):
        raise CLIError(f"--step-deg must be > 0, got {args.step_deg}")
    if args.hull_vertices < 8:
        raise CLIError(f"--hull-vertices must be >= 8, got {args.hull_vertices}")
    band = _refine_band(args.refine_band)
    skip = _skip_pairs(args.skip_pairs)
    if skip and args.model != "per-link":
        raise CLIError("--skip-pairs needs --model per-link (key segments leave out AB-A'B')")
    handle = _handle(args.handle) if args.handle is not None else None
    if handle and args.model != "per-link":
        raise CLIError("--handle needs --model per-link (the key segments' DE reaches the "
                       "tool point)")
    cfg = load_system_arg(args.config, preset=args.preset)
    left, right = _load_arms(args)
    names = left.joint_names or [f"{k + 1}" for k in range(left.n_joints)]
    shut = [nm for nm, lo, up in zip(names, left.lower, left.upper, strict=True) if lo == up]
    if shut:
        print(f"dualarm fit: note: joint {', '.join(shut)} has equal lower and upper limits "
              "(a <limit> without lower/upper reads 0 .. 0, as the URDF specification says): "
              "every other angle of it is out of limits")
    bare = [lk.name for lk in left.links if not lk.meshes]
    if bare:
        print(f"dualarm fit: note: {', '.join(bare)} {'has' if len(bare) == 1 else 'have'} "
              "no collision geometry in the URDF: nothing of "
              f"{'it' if len(bare) == 1 else 'them'} is covered (a frame without a body, "
              "or a link whose <collision> is missing)")
    for lk in left.links:
        if lk.covers:
            print(f"dualarm fit: {lk.name} moves off the chain (its joints are not the "
                  f"arm's): {lk.covers}; rigid in chain frame {lk.frame}")
    if args.model == "per-link":
        from dualarm.geometry.links import fit_links_system, format_links_table

        try:
            fit = fit_links_system(left, right, template=cfg.system, hulls=args.hulls,
                                   max_vertices=args.hull_vertices, refine_band=band,
                                   skip_pairs=skip)
        except ValueError as exc:
            raise CLIError(f"--skip-pairs: {exc}" if "skip_pairs" in str(exc)
                           else str(exc)) from exc
        print(format_links_table(fit))
        system = fit.system
        if handle:
            from dualarm.geometry.links import handle_link

            hl, hr = (handle_link(arm, length=handle[0], radius=handle[1])
                      for arm in (left, right))
            try:
                system = system.replace(links=((*fit.left, hl), (*fit.right, hr)))
            except ValueError as exc:  # e.g. the URDF has a link of that name
                raise CLIError(f"--handle: {exc}") from exc
            print(f"handle: link {hl.link!r} in frame {hl.frame} (the tip link "
                  f"{args.tip_link}), z 0 .. {handle[0]:g} m, radius {handle[1]:g} m: a capsule "
                  "with no mesh (a model choice, not fitted)")
        if fit.base_overlap:
            print(f"dualarm fit: WARNING: the links fixed to the two bases overlap "
                  f"(clearance {fit.base_clearance:.4f} m): the bases are mounted too close "
                  "(that pair is not monitored; `dualarm validate` reports their mesh "
                  "distance)", file=sys.stderr)
    else:
        try:
            fit = fit_system(left, right, template=cfg.system,
                             step=math.radians(args.step_deg))
        except ValueError as exc:
            raise user_error(exc, _CHAIN_FLAGS) from exc
        system = fit.system
        print(format_fit_table(fit))
        if fit.base_overlap:
            ab = ", ".join(lk.link for lk in fit.left.links if lk.segment == 0) or "none"
            print(f"dualarm fit: WARNING: the AB and A'B' capsules overlap (clearance "
                  f"{fit.base_clearance:.4f} m): the links they cover ({ab}, on both arms) "
                  "are not proven apart by the capsules (that pair is not monitored; "
                  "`dualarm validate` reports their mesh distance)", file=sys.stderr)
    from dualarm.model.plausible import waivers_needed

    for name, why in sorted(waivers_needed(system).items()):   # proven values, said aloud
        print(f"dualarm fit: note: {why}: the file waives \"{name}\" (allow_out_of_range), "
              "which also waives that check for a later edit of those keys")
    text = config_to_toml(Config(system=system, sections=cfg.sections,
                                 monitor=cfg.monitor, service=cfg.service, sim=cfg.sim))
    text = text.replace("# dualarm system description",
                        f"# fitted by `{_fit_command(args)}` (docs/concepts/geometry.md)\n"
                        "# dualarm system description", 1)
    # written beside `out` and renamed once it loads back: no broken file is left
    part = out.with_name(out.name + ".part")
    try:
        part.write_text(text, encoding="utf-8")
    except OSError as exc:
        part.unlink(missing_ok=True)
        raise CLIError(f"cannot write {out}: {exc.strerror}") from exc
    try:
        load_config(part)  # what we wrote must load
    except ValueError as exc:  # pragma: no cover - a bug, not a user error
        part.unlink(missing_ok=True)
        raise CLIError(f"the written file does not load back: {exc}") from exc
    try:
        part.replace(out)
    except OSError as exc:
        part.unlink(missing_ok=True)
        raise CLIError(f"cannot write {out}: {exc.strerror}") from exc
    print(f"wrote {out}")
    return 0


def _provenance(args: argparse.Namespace) -> str:
    """The line of validate.md that says how it was made: the command (``--out DIR``
    standing for the directory), the time (UTC), the host and its load."""
    import os
    import platform
    import time

    cmd = _command(["dualarm", "validate", *(["--urdf", args.urdf] if args.urdf else [])],
                   args, (*_CHAIN_DESTS, "samples", "log", "seed"))
    try:
        load = f"load {os.getloadavg()[0]:.2f}"
    except OSError:  # pragma: no cover - no load average on this platform
        load = "load unknown"
    return (f"`{cmd} --out DIR` — {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
            f"{platform.machine()}, {os.cpu_count()} CPUs, {load}")


def _cmd_validate(args: argparse.Namespace) -> int:
    from dualarm.cli._common import CLIError, check_out_dir, load_system_arg, refuse_existing
    from dualarm.geometry.validate import format_validation, scatter_plot, validate

    if args.out:  # before the work: a file in the way or a report there is refused at once
        check_out_dir(args.out)
        refuse_existing([Path(args.out) / n for n in ("validate.md", "validate.png")],
                        overwrite=args.overwrite, noun="a report")

    kw: dict = {}
    if args.log:
        from dualarm.cli._system import read_log_arg
        from dualarm.logs import REPLAY_COLUMNS

        log = read_log_arg(args.log, required=REPLAY_COLUMNS, who="validate")
        if len(log) == 0:
            raise CLIError(f"{args.log}: no rows after the header")
        kw = {"q_left": log.q_left, "q_right": log.q_right}
    else:
        n = 1000 if args.samples is None else args.samples
        if n < 1:
            raise CLIError(f"--samples must be >= 1, got {n}")
        kw = {"samples": n, "seed": args.seed}
    cfg = load_system_arg(args.config, preset=args.preset)
    system = cfg.system
    if args.log:   # a log is judged with the system it records, as replay does
        from dualarm.cli._system import judging_system

        judge = judging_system(args, cfg, log.system, source=args.log)
        print(f"dualarm validate: {judge.line}")
        system = judge.system
        title = judge.record.label
    if args.urdf:
        if not (args.base_link and args.tip_link):
            raise CLIError("--urdf needs --base-link and --tip-link")
        left, right = _load_arms(args)
        from dualarm.geometry.links import carry_meshes

        try:   # the same robot: the system's own arms (chain, tool, key points) judge
            system = system.replace(left=carry_meshes(left, system.left),
                                    right=carry_meshes(right, system.right))
            print(f"dualarm validate: the meshes of {args.urdf} on the system's own arms "
                  "(its chain, tool and key points: the monitor's dc)")
        except ValueError as exc:
            if system.model == "per-link":
                raise CLIError(f"--urdf: {exc}: a per-link system's capsules belong to its "
                               "own robot") from exc
            # another robot: the system's radii, df and pairs on the URDF's chain
            system = system.replace(left=left, right=right)
            print(f"dualarm validate: {args.urdf} is not the system's robot ({exc}): its "
                  "radii, df and pairs are judged on the URDF's chain and key points")
    elif not (system.left.links and system.right.links):
        raise CLIError("the system's arms have no collision meshes (DH arms, or the chain a "
                       "log records): pass --urdf URDF --base-link L --tip-link L")
    try:
        rep = validate(system, **kw)
    except (ImportError, ValueError) as exc:
        msg = str(exc).replace(" (pass check_limits=False to skip this check)",
                               ": the --log's angles are not within this system's limits "
                               "(another robot's log, or degrees?)")
        raise CLIError(f"{args.log}: {msg}" if args.log else msg) from exc
    if not args.log:
        title = args.config or f"preset {cfg.preset}"
    text = format_validation(rep, title=title)
    print(text)
    if args.out:
        d = Path(args.out)
        try:
            write_text(d / "validate.md", f"{text}\n\n{_provenance(args)}\n")
        except OSError as exc:
            raise CLIError(f"cannot write to {d}: {exc.strerror}") from exc
        try:
            scatter_plot(rep, d / "validate.png", title=title)
        except ImportError as exc:
            print(f"dualarm validate: no plot ({exc})", file=sys.stderr)
        print(f"wrote {d / 'validate.md'}, {d / 'validate.png'}")
    return 0 if rep.over == 0 else 1
