"""The system a log carries: the complete description of the DualArmSystem that judged it.

Every log that dualarm writes with a system records it (docs/reference/logs.md): the JSON
document of :func:`log_system` under the Parquet file metadata key ``dualarm.system``, or on
one leading CSV comment line ``# dualarm.system {...}`` before the header. The document::

    {"format": "dualarm.system/1", "name": "iiwa7-covered", "sha256": "<64 hex>",
     "system": {radius, threshold, pairs, base_left, base_right, left, right},
     "monitor": {"policy": "paper", "k_safe": 100.0, ..., "fault_hold": 0.25}}

(a per-link system adds ``model``, ``refine_band`` and ``links``: its capsules and
polytopes, :meth:`LinkCapsule.to_dict`; and ``skip_pairs`` when it leaves link pairs out).

``system`` is :meth:`DualArmSystem.to_dict` (SI units, angles in rad) with every arm
self-contained: a DH arm as its DH table, any other arm (e.g. one read from a URDF) as its
kinematic chain, so the log does not depend on a file of the machine that wrote it.
Floats are written with Python's shortest round-trip repr (unlimited joints as
``Infinity``), so reading it back gives the same system, bit for bit. ``sha256`` is the
SHA-256 of the canonical JSON of ``system`` (sorted keys, no spaces); a reader checks it.
``name`` is the preset it equals ("" when it is no preset); a reader finds it again from
the digest (it is not covered by the sha256). ``monitor``, in a log whose rows a monitor
judged, holds the settings it judged them with (the policy and its parameters, the fault
hold); a reader replays with them unless told otherwise.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

from dualarm.logs.schema import LogFormatError

if TYPE_CHECKING:
    from dualarm.distance.system import DualArmSystem

__all__ = ["DAMAGED_SYSTEM", "SYSTEM_FORMAT", "SYSTEM_KEY", "LogSystem", "as_log_system",
           "link_columns", "log_system", "looks_like_system", "parse_log_system",
           "system_description"]

#: Parquet file metadata key and CSV comment word of the recorded system.
SYSTEM_KEY = "dualarm.system"
#: Why a reader refuses a damaged system record (the end of its message).
DAMAGED_SYSTEM = ("the recorded system cannot be read, and judging with another could call "
                  "a detecting session safe")
#: The ``format`` of the document.
SYSTEM_FORMAT = "dualarm.system/1"

_WORDS = {"radius": "radii", "threshold": "df", "pairs": "pairs", "base_left": "mounting",
          "base_right": "mounting", "left": "left arm", "right": "right arm",
          "model": "model", "refine_band": "refine band", "links": "links",
          "skip_pairs": "skipped pairs"}


@dataclass(frozen=True)
class LogSystem:
    """A system as a log records it.

    Attributes
    ----------
    system : DualArmSystem
    name : str, the preset it equals ("" when none)
    digest : str, SHA-256 (hex) of the canonical description
    description : dict, the ``system`` part of the document (plain JSON values)
    monitor : dict or None
        The monitor settings that judged the rows
        (:func:`dualarm.monitor.settings_record`: the ``[monitor]`` keys, ``policy`` and
        its parameters in SI units, and ``fault_hold`` in s); None when the log does not
        say (a log of joint angles, a log written by another program).
    """

    system: DualArmSystem
    name: str
    digest: str
    description: dict
    monitor: dict | None = None

    @property
    def label(self) -> str:
        """One-line name for messages, e.g. ``iiwa7-covered (sha256 1a2b3c4d5e6f)``."""
        who = f"preset {self.name}" if self.name else "a system that is no preset"
        return f"{who} (sha256 {self.digest[:12]})"

    def text(self) -> str:
        """The JSON document (one line) stored in a log."""
        doc = {"format": SYSTEM_FORMAT, "name": self.name, "sha256": self.digest,
               "system": self.description}
        if self.monitor is not None:
            doc["monitor"] = self.monitor
        return json.dumps(doc, separators=(",", ":"))

    def differences(self, other: LogSystem) -> list[str]:
        """What differs from ``other``: words among radii, df, pairs, mounting, left arm,
        right arm (empty when the two are the same system)."""
        if other.digest == self.digest:
            return []
        a, b = self.description, other.description
        keys = [*_WORDS, *sorted((set(a) | set(b)) - set(_WORDS))]
        out = [_WORDS.get(k, k) for k in keys if a.get(k) != b.get(k)]
        return list(dict.fromkeys(out)) or ["description"]


def _arm_description(arm) -> dict:
    """A self-contained arm table: the DH table of a DH arm, else the kinematic chain."""
    if arm.kind == "dh":
        return arm.to_dict()

    def lst(x):
        return [float(v) for v in x]

    def mat(T):
        return [lst(row) for row in T]

    return {"name": arm.name, "origins": [mat(T) for T in arm.origins],
            "axes": mat(arm.axes), "joint_types": list(arm.joint_types),
            "offsets": lst(arm.offsets), "lower": lst(arm.lower), "upper": lst(arm.upper),
            "tool": mat(arm.tool), "key_frames": [int(k) for k in arm.key_frames],
            "key_offsets": mat(arm.key_offsets), "joint_names": list(arm.joint_names)}


def system_description(system: DualArmSystem) -> dict:
    """The ``system`` part of the document: plain JSON values, every arm self-contained."""
    d = system.to_dict()
    d["left"] = _arm_description(system.left)
    d["right"] = _arm_description(system.right)
    return d


def _digest(description: dict) -> str:
    text = json.dumps(description, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _preset_name(digest: str, description: dict) -> str:
    """The preset whose system has this digest ("" if none): among the default preset,
    ``paper``, those built in this process and those made of the same model and arms
    (:func:`dualarm.geometry.presets.presets_like`; only those are built to compare)."""
    from dualarm.geometry import presets as P

    model = "per-link" if "links" in description else "key-segments"
    joints = description.get("left", {}).get("joint_names")
    names = dict.fromkeys((P.DEFAULT_PRESET, "paper", *P.built_presets(),
                           *P.presets_like(model, None if joints is None else tuple(joints))))
    for name in names:
        if _digest(system_description(P.preset(name).system)) == digest:
            return name
    return ""


def log_system(system: DualArmSystem, *, name: str | None = None,
               monitor: dict | None = None) -> LogSystem:
    """The record of ``system``; ``name``: its preset (None: found among the presets);
    ``monitor``: the monitor settings that judge the rows (:attr:`LogSystem.monitor`)."""
    desc = system_description(system)
    digest = _digest(desc)
    return LogSystem(system=system,
                     name=_preset_name(digest, desc) if name is None else str(name),
                     digest=digest, description=desc, monitor=_monitor_of(monitor, "`monitor`"))


def _monitor_of(value, where: str) -> dict | None:
    """``value`` as monitor settings: None, or a table of names and numbers (a policy name
    for ``policy``); ValueError naming ``where`` otherwise."""
    if value is None:
        return None
    ok = isinstance(value, dict) and all(
        isinstance(k, str) and (isinstance(v, str) if k == "policy" else
                                isinstance(v, (int, float)) and not isinstance(v, bool))
        for k, v in value.items())
    if not ok:
        raise ValueError(f"{where}: the monitor settings are not a table of names and numbers")
    return dict(value)


def as_log_system(value) -> LogSystem | None:
    """None, a LogSystem, or a DualArmSystem (recorded with :func:`log_system`)."""
    if value is None or isinstance(value, LogSystem):
        return value
    from dualarm.distance.system import DualArmSystem

    if isinstance(value, DualArmSystem):
        return log_system(value)
    raise TypeError(f"Expected `system` to be a DualArmSystem, a LogSystem or None, got "
                    f"{type(value).__name__}")


def link_columns(system) -> tuple[str, ...]:
    """``("link_pair",)`` for a per-link system (a DualArmSystem or LogSystem), else ``()``:
    the schema columns a log of ``system`` has after LOG_COLUMNS."""
    if isinstance(system, LogSystem):
        system = system.system
    from dualarm.logs.schema import LINK_PAIR

    return (LINK_PAIR,) if getattr(system, "model", "") == "per-link" else ()


def _build(desc: dict) -> DualArmSystem:
    from types import SimpleNamespace

    import numpy as np

    from dualarm.distance.system import DualArmSystem
    from dualarm.model.arm import Arm
    from dualarm.model.plausible import waivers_needed

    radius = desc["radius"]
    kw = {}
    if desc.get("model", "key-segments") == "per-link":
        from dualarm.model.links import LinkCapsule

        kw["links"] = tuple(tuple(LinkCapsule.from_dict(row, where=f"{side} link {k + 1}")
                                  for k, row in enumerate(desc["links"][side]))
                            for side in ("left", "right"))
        kw["refine_band"] = float(desc["refine_band"])
        kw["skip_pairs"] = tuple(tuple(p) for p in desc.get("skip_pairs", ()))
    left, right = Arm.from_dict(desc["left"]), Arm.from_dict(desc["right"])
    base_left = np.array(desc["base_left"], dtype=np.float64)
    base_right = np.array(desc["base_right"], dtype=np.float64)
    radius = radius if isinstance(radius, float) else np.array(radius, dtype=np.float64)
    # built as recorded, with exactly the waivers its values need (none for a plausible
    # system: a later replace() is checked as any other system's), known before the build
    parts = SimpleNamespace(left=left, right=right, base_left=base_left,
                            base_right=base_right, links=kw.get("links"),
                            radii=np.broadcast_to(np.asarray(radius, dtype=np.float64), (2, 4)),
                            threshold=float(desc["threshold"]))
    return DualArmSystem(left=left, right=right, base_left=base_left, base_right=base_right,
                         radius=radius, threshold=float(desc["threshold"]),
                         pairs=desc["pairs"], allow_out_of_range=waivers_needed(parts), **kw)


def _no_repeated_keys(pairs: list) -> dict:
    """A JSON object whose keys are each given once (json keeps the last of a repeated
    key silently)."""
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set = set()
        twice = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise ValueError(f"the key {twice!r} is given twice")
    return out


def looks_like_system(name: str, text: str = "") -> bool:
    """Whether a CSV comment line (``name`` its text) or a Parquet metadata entry
    (``name`` its key, ``text`` its value) that is not the system record is a damaged one:
    the document's format string in it, its ``"sha256"`` and ``"system"`` keys, or a word
    within two edits of :data:`SYSTEM_KEY` followed by a JSON object (``#dualarm.system {``,
    ``# dualarm.sysXem {``; a Parquet key whose value is one). A reader refuses such a file
    rather than judge it with the default system; a comment such as ``# dualarm.systemd
    unit`` is no record."""
    import difflib

    if SYSTEM_FORMAT in name or SYSTEM_FORMAT in text:
        return True
    doc = text if text else name
    if '"sha256"' in doc and '"system"' in doc and "{" in doc:
        return True   # the document itself, its format and keyword both damaged
    body = name.lstrip("#\ufeff \t")
    word = body.split("{", 1)[0].split(None, 1)[0] if body.split() else ""
    rest = body[len(word):].lstrip() if text == "" else text.lstrip()
    close = difflib.SequenceMatcher(None, word.lower(), SYSTEM_KEY).ratio() >= 0.85
    return bool(word) and close and rest.startswith("{")


def parse_log_system(text: str, *, where: str) -> LogSystem:
    """The LogSystem of a stored document; LogFormatError (one line naming ``where``) if
    it is not a valid document or its sha256 does not match its description."""
    try:
        doc = json.loads(text, object_pairs_hook=_no_repeated_keys)
    except ValueError as exc:
        raise LogFormatError(f"{where}: the recorded system is not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != SYSTEM_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise LogFormatError(f"{where}: the recorded system has format {got!r}, expected "
                             f"{SYSTEM_FORMAT!r}")
    desc = doc.get("system")
    if not isinstance(desc, dict) or _digest(desc) != doc.get("sha256"):
        raise LogFormatError(f"{where}: the recorded system does not match its sha256 (the "
                             "description is damaged)")
    try:
        system = _build(desc)
    except (KeyError, TypeError, ValueError) as exc:
        raise LogFormatError(f"{where}: the recorded system cannot be built: "
                             f"{str(exc).splitlines()[0] if str(exc) else exc!r}") from None
    try:
        monitor = _monitor_of(doc.get("monitor"), where)
    except ValueError as exc:
        raise LogFormatError(str(exc)) from None
    # the name is not covered by the sha256: it is the preset this system equals today,
    # found by its digest, not what the file says
    return LogSystem(system=system, name=_preset_name(doc["sha256"], desc),
                     digest=doc["sha256"], description=desc, monitor=monitor)
