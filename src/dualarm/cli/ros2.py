"""``dualarm ros2``: the monitor on ROS 2 topics over DDS."""

from __future__ import annotations

import os
import sys

# ---------------------------------------------------------------------- command line
#: Parameters of dualarm.service.ros2.Ros2Bridge and the flags that set them.
_ROS2_FLAGS = {"domain_id": "--domain", "timeout": "--timeout", "idle": "--idle",
               "log": "--log", "joint_names['left']": "--left-joints",
               "joint_names['right']": "--right-joints", "left_topic": "--left-topic",
               "right_topic": "--right-topic", "namespace": "--namespace"}


def _cmd_ros2(args) -> int:
    import json
    import signal

    from dualarm.cli._common import (
        CLIError,
        joint_names_arg,
        load_system_arg,
        preset_arg,
        user_error,
    )
    from dualarm.monitor import StiffnessPolicy
    from dualarm.service.ros2 import LOOPBACK_URI, Ros2Bridge

    if args.loopback:
        os.environ["CYCLONEDDS_URI"] = LOOPBACK_URI
    cfg = load_system_arg(args.config, preset=preset_arg(args))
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
    try:
        policy = StiffnessPolicy.from_dict(mon) if mon else StiffnessPolicy()
        bridge = Ros2Bridge(cfg.system, policy, domain_id=domain, left_topic=args.left_topic,
                            right_topic=args.right_topic, namespace=args.namespace,
                            timeout=args.timeout, idle=args.idle, joint_names=names,
                            log=args.log)
    except (ImportError, TypeError, ValueError) as exc:
        raise user_error(exc, _ROS2_FLAGS) from exc
    except Exception as exc:  # DDS could not start (e.g. a bad CYCLONEDDS_URI)
        raise CLIError(f"cannot start DDS: {' '.join(str(exc).split())}") from exc
    old = {s: signal.signal(s, lambda *_: bridge.stop()) for s in (signal.SIGINT,
                                                                    signal.SIGTERM)}
    print(f"dualarm ros2: domain {domain}, subscribed {args.left_topic}, {args.right_topic}; "
          f"publishing {args.namespace}/status, /state, /clearance, /left/stiffness, "
          f"/right/stiffness; policy {policy.kind}; Ctrl-C to stop", file=sys.stderr,
          flush=True)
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
    if not any(s.get("accepted", {}).values()):
        print(f"dualarm ros2: no joint state was received on {args.left_topic} or "
              f"{args.right_topic}: nothing was judged (exit status 1)", file=sys.stderr)
        return 1
    return 0


def register(subparsers) -> None:
    """Add ``dualarm ros2`` to the command line."""
    from dualarm.cli._common import (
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
    p.add_argument("--loopback", action="store_true",
                   help="DDS on the loopback interface only (sets CYCLONEDDS_URI)")
    add_joint_names_args(p)
    p.add_argument("--timeout", type=watchdog_timeout_arg, default=0.005, metavar="S",
                   help="an arm's data older than this is stale (default 0.005 s)")
    p.add_argument("--idle", type=positive_arg, default=1.0, metavar="S",
                   help="watchdog ticks stop after this long without data (default 1 s)")
    p.add_argument("--duration", type=positive_arg, default=None, metavar="S",
                   help="stop after this many seconds (default: until Ctrl-C / SIGTERM)")
    p.add_argument("--log", metavar="FILE",
                   help="CSV log of every tick, as `dualarm monitor --log`; a live log is "
                        "never replaced: an existing FILE is refused")
    add_system_args(p, default_preset=DEFAULT_PRESET, policy=True,
                    config_help="TOML system description (default: --preset); its "
                                "[monitor] table sets the policy")
    p.set_defaults(func=_cmd_ros2)
