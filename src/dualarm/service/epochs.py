"""Epochs that never repeat: the clock rule of protocol 2 and the monitor's epoch file.

Version-2 epochs must increase (docs/reference/protocol.md, *Sequence numbers and epochs*). A sender
takes the Unix time in seconds at start, and the last epoch + 1 when that is not above it
(:func:`new_epoch`). Within one process that needs no file; across restarts of the
monitor it does: two runs started within one second, or a run started after the wall
clock was stepped back, would otherwise reuse or lower the server's epoch, and every
client that saw the earlier run would drop the new run's answers (``old`` / ``old_epoch``).

:class:`EpochFile` is the monitor's memory across restarts (``dualarm monitor
--epoch-file``, by default the key file's path + ``.epochs``): its own last epoch, and the
high-water mark (epoch, seq) of each arm's accepted joint states, so that a datagram
recorded in an earlier run and replayed after a restart is dropped as it would have been
before the restart. The format (ASCII, one record per line, ``#`` comments)::

    server EPOCH
    left EPOCH SEQ
    right EPOCH SEQ

Standard library only (no numpy).
"""

from __future__ import annotations

import math
import os
import stat
import threading
import time
from pathlib import Path

__all__ = ["EpochFile", "new_epoch"]

_U32 = 0xFFFFFFFF
_U64 = 0xFFFFFFFFFFFFFFFF
_last_epoch: dict[str, int] = {}
_HEAD = ("# dualarm monitor epochs (docs/reference/protocol.md): the server's last epoch and each\n"
         "# arm's last accepted (epoch, seq). Written by the monitor; do not edit while it\n"
         "# runs. Deleting it lets datagrams recorded before the next start be replayed\n"
         "# until the genuine arm speaks.\n")


def new_epoch(role: str = "", *, after: int = 0) -> int:
    """A version-2 epoch: ``max(Unix time in s, last + 1)`` where ``last`` is the larger of
    ``after`` and the last epoch this process made for ``role``. Never 0.

    Raises ValueError when ``last`` is already 2**32 - 1 (the u32 is exhausted: make a
    new key file, with which every epoch may start again).
    """
    last = max(int(after), _last_epoch.get(role, 0))
    if last >= _U32:
        raise ValueError("the epoch is at its largest value (2**32 - 1): make a new key "
                         "file (`dualarm keygen`) and delete the epoch file")
    e = max(int(time.time()) & _U32, last + 1, 1)
    _last_epoch[role] = e
    return e


class EpochFile:
    """The monitor's epoch file: its last epoch and the arms' high-water marks.

    Parameters
    ----------
    path : path
        The file; it need not exist (a first start). Its directory must be writable.

    Attributes
    ----------
    server : int
        The last server epoch recorded (0: none).
    marks : dict "left"/"right" -> (epoch, seq) or None
        Each arm's last accepted joint state recorded (None: never heard).
    saves : int
        Writes so far.

    Raises ValueError (one line naming the file and line) on a malformed file or one that
    group or others may write.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.server = 0
        self.marks: dict[str, tuple[int, int] | None] = {"left": None, "right": None}
        self.saves = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return
        except OSError as exc:
            raise ValueError(f"cannot read the epoch file {self.path}: "
                             f"{exc.strerror or exc}") from None
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"the epoch file {self.path} is not a regular file")
        if st.st_mode & 0o022:
            raise ValueError(f"the epoch file {self.path} is writable by group or others "
                             f"(mode {stat.S_IMODE(st.st_mode):04o}); run `chmod 600 "
                             f"{self.path}`")
        try:
            text = self.path.read_bytes().decode("ascii")
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"cannot read the epoch file {self.path}: "
                             f"{getattr(exc, 'strerror', None) or 'not ASCII text'}") from None
        seen = set()
        for no, line in enumerate(text.split("\n"), 1):
            f = line.split()
            if not f or f[0].startswith("#"):
                continue
            ok = f[0] not in seen and ((f[0] == "server" and len(f) == 2)
                                       or (f[0] in ("left", "right") and len(f) == 3))
            try:
                v = [int(x) for x in f[1:]] if ok else []
            except ValueError:
                ok = False
            if ok and not (0 <= v[0] <= _U32 and (len(v) < 2 or 0 <= v[1] <= _U64)):
                ok = False
            if not ok:
                raise ValueError(f"epoch file {self.path}, line {no}: expected `server EPOCH`"
                                 ", `left EPOCH SEQ` or `right EPOCH SEQ` (integers), each "
                                 "at most once")
            seen.add(f[0])
            if f[0] == "server":
                self.server = v[0]
            else:
                self.marks[f[0]] = (v[0], v[1])

    def next_server_epoch(self) -> int:
        """The epoch of a new server run, ``max(Unix time, last + 1)``, recorded at once
        (written and fsynced before it is used: a crash right after cannot reuse it).

        Raises ValueError if the file cannot be written.
        """
        e = new_epoch("server", after=self.server)
        self.server = e
        self.save(sync=True)
        return e

    def _text(self) -> str:
        lines = [_HEAD, f"server {self.server}\n"]
        for a in ("left", "right"):
            m = self.marks[a]
            if m is not None:
                lines.append(f"{a} {m[0]} {m[1]}\n")
        return "".join(lines)

    def save(self, *, sync: bool = True) -> None:
        """Write the file atomically (a temporary file renamed over it, mode 0600);
        ``sync``: fsync the file and its directory (survives a power loss).

        Raises ValueError (one line) if it cannot be written.
        """
        with self._lock:
            data = self._text().encode("ascii")
            tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
            try:
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
                try:
                    os.write(fd, data)
                    if sync:
                        os.fsync(fd)
                finally:
                    os.close(fd)
                os.replace(tmp, self.path)
                if sync:
                    dfd = os.open(self.path.parent, os.O_RDONLY)
                    try:
                        os.fsync(dfd)
                    finally:
                        os.close(dfd)
            except OSError as exc:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
                raise ValueError(f"cannot write the epoch file {self.path}: "
                                 f"{exc.strerror or exc}") from None
            self.saves += 1

    def follow(self, marks, *, period: float = 1.0, poll: float = 0.1,
               on_error=None) -> None:
        """Keep the file up to date from a background thread (off the server's loop).

        ``marks()`` returns {"left": (epoch, seq) or None, "right": ...} (each pair read
        at once, e.g. JointStateReceiver.marks). Checked every ``poll`` s: a new epoch is
        written and fsynced at once; a higher seq at most every ``period`` s (written,
        not fsynced). :meth:`close` stops the thread and writes the final marks (fsync).
        ``on_error(message)`` is called (once per distinct message) when a write fails.
        """
        if not (math.isfinite(period) and period > 0 and math.isfinite(poll) and poll > 0):
            raise ValueError("Expected `period` and `poll` to be finite numbers > 0 (s)")
        self._marks_fn = marks
        self._on_error = on_error

        def run() -> None:
            last_save = time.monotonic()
            said = ""
            while not self._stop.wait(poll):
                now = time.monotonic()
                cur = marks()
                new_epoch_seen = any(
                    cur[a] is not None and (self.marks[a] is None
                                            or cur[a][0] != self.marks[a][0])
                    for a in ("left", "right"))
                changed = any(cur[a] != self.marks[a] for a in ("left", "right"))
                if not (new_epoch_seen or (changed and now - last_save >= period)):
                    continue
                before = dict(self.marks)
                self._merge(cur)
                try:
                    self.save(sync=new_epoch_seen)
                    last_save = now
                except ValueError as exc:
                    self.marks = before        # not written: tried again next time
                    if on_error is not None and str(exc) != said:
                        on_error(str(exc))
                    said = str(exc)

        self._thread = threading.Thread(target=run, name="dualarm-epochs", daemon=True)
        self._thread.start()

    def _merge(self, cur) -> None:
        for a in ("left", "right"):
            if cur[a] is not None:
                self.marks[a] = cur[a]

    def close(self) -> None:
        """Stop the background thread (if any) and write the final marks, fsynced.
        Idempotent; a failing write is reported through ``on_error`` (not raised)."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(10)
        self._thread = None
        self._merge(self._marks_fn())
        try:
            self.save(sync=True)
        except ValueError as exc:
            if self._on_error is not None:
                self._on_error(str(exc))
