"""``dualarm ros2``: the monitor on ROS 2 topics over DDS."""

from __future__ import annotations

import os
import sys

# ---------------------------------------------------------------------- command line
#: Parameters of dualarm.service.ros2.Ros2Bridge and the flags that set them.
_ROS2_FLAGS = {"domain_id": "--domain", "timeout": "--timeout", "idle": "--idle",
               "log": "--log", "joint_names['left']": "--left-joints",
               "joint_names['right']": "--right-joints", "left_topic": "--left-topic",
               "right_topic": "--right-topic", "namespace": "--namespace",
               "node_name": "--node-name", "distro": "--distro"}


def _cmd_ros2(args) -> int:
    import json
    import signal

    from dualarm.cli._common import (
        CLIError,
        fault_hold_of,
        joint_names_arg,
        load_system_arg,
        preset_arg,
        require_seven_joints,
        user_error,
    )
    from dualarm.monitor import StiffnessPolicy
    from dualarm.service.ros2 import Discovery, Ros2Bridge, gid_size

    try:
        discovery = Discovery.from_env(localhost=args.localhost)
        gid_size(args.distro if args.distro is not None else os.environ.get("ROS_DISTRO"))
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    cfg = load_system_arg(args.config, preset=preset_arg(args))
    require_seven_joints(cfg.system)
    mon = dict(cfg.sections.get("monitor", {}))
    if args.policy:
        mon.pop("kind", None)
        mon["policy"] = args.policy
    names = joint_names_arg(args)
    domain = args.domain
    if domain is None:
        env = os.environ.get("ROS_DOMAIN_ID", "0")
        try:
            domain = int(env)
        except ValueError:
            raise CLIError(f"ROS_DOMAIN_ID must be an integer, got {env!r}") from None
    timeout, idle = watchdog_of(args, cfg)
    try:
        policy = StiffnessPolicy.from_dict(mon) if mon else StiffnessPolicy()
        bridge = Ros2Bridge(cfg.system, policy, domain_id=domain, left_topic=args.left_topic,
                            right_topic=args.right_topic, namespace=args.namespace,
                            timeout=timeout, idle=idle, joint_names=names,
                            log=args.log, discovery=discovery, node_name=args.node_name,
                            distro=args.distro,
                            notify=lambda m: print(f"dualarm ros2: {m}", file=sys.stderr,
                                                   flush=True),
                            fault_hold=fault_hold_of(args, cfg))
    except (ImportError, TypeError, ValueError) as exc:
        raise user_error(exc, _ROS2_FLAGS) from exc
    except Exception as exc:  # DDS could not start (e.g. a bad CYCLONEDDS_URI)
        raise CLIError(f"cannot start DDS: {' '.join(str(exc).split())}") from exc
    old = {s: signal.signal(s, lambda *_: bridge.stop()) for s in (signal.SIGINT,
                                                                    signal.SIGTERM)}
    print(f"dualarm ros2: domain {domain}, subscribed {args.left_topic}, {args.right_topic}; "
          f"publishing {args.namespace}/status, /state, /clearance, /left/stiffness, "
          f"/right/stiffness; policy {policy.kind}, fault hold {bridge.engine.fault_hold:g} s; "
          "Ctrl-C to stop", file=sys.stderr,
          flush=True)
    from dualarm.cli._system import system_summary

    head, what, _ = system_summary(args, cfg)
    print(f"dualarm ros2: system {head}: {what}", file=sys.stderr, flush=True)
    wd = bridge.watchdog()
    print(f"dualarm ros2: discovery {discovery.describe()}; node /{bridge.node_name} on "
          f"ros_discovery_info ({bridge.gid_size}-octet GIDs); watchdog: {wd['rule']}",
          file=sys.stderr, flush=True)
    try:
        s = bridge.run(duration=args.duration)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        bridge.close()
    s = bridge.summary()  # after close: the log counts are final
    print(json.dumps(s, sort_keys=True, allow_nan=False))
    log = s.get("log")
    if log and (log["not_logged"] or log["written"] != log["queued"]):
        print(f"dualarm ros2: WARNING: {log['queued'] - log['written']} ticks are NOT in the "
              f"log {log['path']}", file=sys.stderr)
        return 1
    why = nothing_judged(s, args.left_topic, args.right_topic)
    if why:
        print(f"dualarm ros2: {why} (exit status 1)", file=sys.stderr)
        return 1
    return 0


def watchdog_of(args, cfg) -> tuple[float | None, float]:
    """(timeout, idle) of the bridge, s: ``--timeout`` / ``--idle``, else ``[service]
    timeout`` / ``idle`` of ``--config`` where the file sets them, else None (each arm's
    timeout follows its stream) and 1 s."""
    svc = cfg.sections.get("service", {})
    timeout = args.timeout
    if timeout is None and "timeout" in svc:
        timeout = float(cfg.service.timeout)
    idle = args.idle
    if idle is None:
        idle = float(cfg.service.idle) if "idle" in svc else 1.0
    return timeout, idle


def nothing_judged(summary: dict, left_topic: str, right_topic: str) -> str:
    """Why a bridge run with ``summary`` (Ros2Bridge.summary) judged nothing, "" if it
    judged: no joint state at all, none of one arm (every tick a fault), or every tick a
    fault. A bridge that judged nothing has not shown that the lab's topics reach it."""
    acc = summary.get("accepted", {})
    rej = summary.get("rejected", {})
    con = summary.get("writer_conflicts", {})

    def why_none(arm: str, topic: str) -> str:
        if con.get(arm):
            return (f"{con[arm]} joint states on {topic} came from more than one writer and "
                    f"were not judged (the {arm} arm)")
        if rej.get(arm):
            flag = "--left-joints" if arm == "left" else "--right-joints"
            return (f"{rej[arm]} joint states on {topic} were rejected: their names do not "
                    f"map onto the {arm} arm's joints, or a message was malformed (name "
                    f"them with {flag}; docs/guides/ros2.md)")
        return f"no joint state was received on {topic} (the {arm} arm)"

    if not any(acc.values()):
        if not any(rej.values()) and not any(con.values()):
            return (f"no joint state was received on {left_topic} or {right_topic}: "
                    "nothing was judged")
        parts = [why_none(arm, topic) for arm, topic in (("left", left_topic),
                                                         ("right", right_topic))]
        return "; ".join(parts) + ": nothing was judged"
    for arm, topic in (("left", left_topic), ("right", right_topic)):
        if not acc.get(arm):
            return f"{why_none(arm, topic)}: every tick was a fault, nothing was judged"
    ticks = summary.get("ticks", 0)
    if ticks and summary.get("states", {}).get("fault", 0) == ticks:
        return "every tick was a fault: nothing was judged"
    return ""


def register(subparsers) -> None:
    """Add ``dualarm ros2`` to the command line."""
    from dualarm.cli._common import (
        HIDDEN,
        add_joint_names_args,
        add_system_args,
        positive_arg,
        watchdog_timeout_arg,
    )
    from dualarm.geometry.presets import DEFAULT_PRESET

    p = subparsers.add_parser(
        "ros2", help="the monitor on ROS 2 topics over DDS (no ROS installation)",
        description="Subscribe to the two arms' sensor_msgs/JointState topics and publish "
                    "the monitor's answer (diagnostic_msgs/DiagnosticArray, std_msgs/String, "
                    "Float64MultiArray, Float64 stiffness per arm) over DDS (cyclonedds), "
                    "ROS 2 wire format; docs/guides/ros2.md. Prints a JSON summary at exit.")
    p.add_argument("--left-topic", default="/left/joint_states", metavar="TOPIC",
                   help="sensor_msgs/JointState topic of the left arm (default "
                        "/left/joint_states)")
    p.add_argument("--right-topic", default="/right/joint_states", metavar="TOPIC",
                   help="sensor_msgs/JointState topic of the right arm (default "
                        "/right/joint_states)")
    p.add_argument("--namespace", default="/dualarm", metavar="NS",
                   help="prefix of the published topics (default /dualarm)")
    p.add_argument("--domain", type=int, default=None, metavar="ID",
                   help="ROS 2 domain id (default: $ROS_DOMAIN_ID, else 0)")
    p.add_argument("--localhost", action="store_true",
                   help="discover on this host only, as ROS_LOCALHOST_ONLY=1 / "
                        "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (also taken from those "
                        "variables when set; docs/guides/ros2.md)")
    p.add_argument("--loopback", dest="localhost", action="store_true", help=HIDDEN)
    p.add_argument("--node-name", default="dualarm_monitor", metavar="NAME",
                   help="ROS 2 node name announced on ros_discovery_info (default "
                        "dualarm_monitor)")
    p.add_argument("--distro", default=None, metavar="NAME",
                   help="ROS 2 distribution of the peers, for the GID layout of "
                        "ros_discovery_info: humble (24 octets) or jazzy (16) ... "
                        "(default: $ROS_DISTRO, else humble)")
    add_joint_names_args(p)
    p.add_argument("--timeout", type=watchdog_timeout_arg, default=None, metavar="S",
                   help="an arm's data older than this is stale (default: [service] "
                        "timeout of --config, else each arm's timeout follows its stream: "
                        "4 x the median interval, within 5 ms .. 0.1 s, 5 ms until the "
                        "period is known)")
    p.add_argument("--idle", type=positive_arg, default=None, metavar="S",
                   help="watchdog ticks stop after this long without data (default: "
                        "[service] idle of --config, else 1 s)")
    p.add_argument("--duration", type=positive_arg, default=None, metavar="S",
                   help="stop after this many seconds (default: until Ctrl-C / SIGTERM)")
    p.add_argument("--log", metavar="FILE",
                   help="CSV log of every tick, as `dualarm monitor --log`; a live log is "
                        "never replaced: an existing FILE is refused")
    add_system_args(p, default_preset=DEFAULT_PRESET, policy=True, fault_hold=True,
                    config_help="TOML system description (default: --preset); its "
                                "[monitor] table sets the policy")
    p.set_defaults(func=_cmd_ros2)
