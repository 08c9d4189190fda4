"""Options of the simulation from a config file's ``[sim]`` table."""

from __future__ import annotations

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
