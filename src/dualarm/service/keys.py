"""Key files of the monitor protocol: the per-arm HMAC keys and the status stream's key.

A key file (``dualarm keygen --out FILE``) is ASCII text, one key per line; the grammar is
defined in docs/reference/protocol.md (*Key file*) and implemented identically by the Java client
(clients/java, ``KeyFile``)::

    file    = *line
    line    = *blank [entry / comment] *blank (LF / CR LF / CR / end of file)
    entry   = name 1*blank hex64
    name    = "left" / "right" / "status"        ; lower case, each at most once
    hex64   = 64 hex digits, either case         ; 32 bytes
    comment = "#" *(printable ASCII / blank)     ; "#" the first non-blank character
    blank   = SP / HTAB

Any other byte (a control character, DEL, a byte >= 0x80, a UTF-8 byte-order mark) makes
the file invalid, with a one-line error naming the file, the line and the byte. Loading
also refuses a file that is not a regular file or that group or others may access.

The server needs ``left`` and ``right`` (and ``status`` to sign a status stream); a
controller needs only its own arm's line, a viewer only the ``status`` line. Key bytes
never appear in an error, a ``repr``, a log or a pickle. Standard library only.
"""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

__all__ = ["KEY_NAMES", "KEY_SIZE", "ArmKeys", "generate_keys", "load_keys", "parse_keys",
           "write_keys"]

#: Bytes of each key.
KEY_SIZE = 32
#: The names a key file may hold, in the order keygen writes them.
KEY_NAMES: tuple[str, ...] = ("left", "right", "status")
_KEY_HEAD = ("# dualarm key file: HMAC-SHA256 keys, hex: one per arm (protocol 2) and one\n"
             "# for the status stream. Secret: keep it mode 0600. Give each controller only\n"
             "# its own line and a viewer only the status line (docs/reference/protocol.md).\n")
_BOM = b"\xef\xbb\xbf"
_HEX = frozenset(b"0123456789abcdefABCDEF")
_ALLOWED = frozenset(range(0x20, 0x7F)) | {0x09, 0x0A, 0x0D}


class ArmKeys:
    """The keys of protocol 2 (32 bytes each; None: not held).

    ``left``, ``right``: the arms' HMAC keys (datagrams of and to that arm); ``status``:
    the key that signs the status stream for viewers (docs/guides/view.md). The server needs the
    arms' keys; a controller holds only its own, a viewer only ``status``. The key bytes
    are never part of ``repr``/``str`` (so they cannot reach a log or a console by
    accident) and the object refuses pickling.
    """

    __slots__ = ("left", "right", "status")

    def __init__(self, left: bytes | None = None, right: bytes | None = None, *,
                 status: bytes | None = None) -> None:
        for k, nm in ((left, "left"), (right, "right"), (status, "status")):
            if k is not None and (not isinstance(k, bytes) or len(k) < 16):
                raise ValueError(f"Expected the `{nm}` key to be bytes of length >= 16")
        if left is None and right is None and status is None:
            raise ValueError("Expected at least one key")
        self.left = left
        self.right = right
        self.status = status

    def get(self, name: str) -> bytes | None:
        """The key called ``name`` ("left", "right" or "status"), or None."""
        return getattr(self, name) if name in KEY_NAMES else None

    def only(self, name: str) -> ArmKeys:
        """The keys restricted to one name (what that arm's controller, or a viewer for
        "status", holds)."""
        k = self.get(name)
        if k is None:
            what = "status stream" if name == "status" else f"{name} arm"
            raise ValueError(f"the key file has no key for the {what}")
        return ArmKeys(**{name: k})

    def __repr__(self) -> str:
        have = [a for a in KEY_NAMES if self.get(a) is not None]
        return f"ArmKeys({', '.join(have)}: hidden)"

    __str__ = __repr__

    def __reduce__(self):
        raise TypeError("ArmKeys are not picklable (they would leave the process)")


def generate_keys() -> ArmKeys:
    """Three fresh random keys, left, right and status (``secrets.token_bytes(32)`` each)."""
    return ArmKeys(secrets.token_bytes(KEY_SIZE), secrets.token_bytes(KEY_SIZE),
                   status=secrets.token_bytes(KEY_SIZE))


def write_keys(path: str | os.PathLike, keys: ArmKeys) -> Path:
    """Write a key file with mode 0600 (the keys ``keys`` holds, in the order left, right,
    status); refuses to overwrite an existing file.

    Raises FileExistsError if ``path`` exists, OSError if it cannot be written (then no
    file is left).
    """
    path = Path(path)
    text = _KEY_HEAD + "".join(f"{a} {keys.get(a).hex()}\n" for a in KEY_NAMES
                               if keys.get(a) is not None)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        try:
            os.fchmod(fd, 0o600)
            data = text.encode("ascii")
            if os.write(fd, data) != len(data):
                raise OSError(28, "No space left on device", str(path))
            os.fsync(fd)
        finally:
            os.close(fd)
    except BaseException:   # the file is ours (O_EXCL): leave no empty key file behind
        path.unlink(missing_ok=True)
        raise
    return path


def _lines(data: bytes):
    """(line number, bytes of the line without its break) for LF, CR LF and CR breaks."""
    n = len(data)
    i = 0
    no = 0
    while i < n:
        j = i
        while j < n and data[j] not in (0x0A, 0x0D):
            j += 1
        no += 1
        yield no, data[i:j]
        if j < n and data[j] == 0x0D and j + 1 < n and data[j + 1] == 0x0A:
            j += 1
        i = j + 1


def parse_keys(data: bytes, name: str = "<key file>") -> ArmKeys:
    """The keys of the bytes of a key file (the grammar of this module's docstring).

    ``name`` names the file in errors. Raises ValueError with a one-line message naming
    ``name`` (and the line) and never containing key material.
    """
    if data.startswith(_BOM):
        raise ValueError(f"the key file {name} starts with a UTF-8 byte-order mark (bytes "
                         "EF BB BF): save it as plain ASCII without one")
    found: dict[str, bytes] = {}
    for no, line in _lines(data):
        for c in line:
            if c not in _ALLOWED:
                raise ValueError(f"key file {name}, line {no}: byte 0x{c:02X} is not allowed "
                                 "(ASCII text: printable characters, space, TAB, line "
                                 "breaks)")
        fields = line.replace(b"\t", b" ").split()
        if not fields or fields[0].startswith(b"#"):
            continue
        nm = fields[0].decode("ascii")
        if len(fields) != 2 or nm not in KEY_NAMES or nm in found:
            raise ValueError(f"key file {name}, line {no}: expected `left HEX`, `right HEX` "
                             "or `status HEX`, each at most once")
        h = fields[1]
        if len(h) != 2 * KEY_SIZE or not _HEX.issuperset(h):
            raise ValueError(f"key file {name}, line {no}: expected {KEY_SIZE} bytes as "
                             f"{2 * KEY_SIZE} hex digits")
        found[nm] = bytes.fromhex(h.decode("ascii"))
    if not found:
        raise ValueError(f"the key file {name} holds no key")
    return ArmKeys(found.get("left"), found.get("right"), status=found.get("status"))


def load_keys(path: str | os.PathLike, *, arms: tuple[str, ...] = ()) -> ArmKeys:
    """Read a key file (``dualarm keygen``): lines ``left HEX``, ``right HEX``,
    ``status HEX``, ``#`` comments (grammar: this module's docstring, docs/reference/protocol.md).

    Parameters
    ----------
    path : path of the key file
    arms : tuple of "left"/"right"/"status"
        Keys that must be present.

    Raises
    ------
    ValueError
        With a one-line message (never containing key material): the file is missing, not
        a regular file, readable or writable by group or others, malformed, or one of its
        keys is one byte repeated or the key of another role.
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ValueError(f"cannot read the key file {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"the key file {path} is not a regular file")
    if st.st_mode & 0o077:
        raise ValueError(f"the key file {path} is accessible by group or others (mode "
                         f"{stat.S_IMODE(st.st_mode):04o}); run `chmod 600 {path}`")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read the key file {path}: {exc.strerror or exc}") from None
    keys = parse_keys(data, str(path))
    seen: dict[bytes, str] = {}
    for a in KEY_NAMES:   # beyond the grammar: keys that are no secret between the roles
        k = keys.get(a)
        if k is None:
            continue
        if len(set(k)) == 1:
            raise ValueError(f"the {a} key of {path} is one byte repeated: not a secret "
                             "(make keys with `dualarm keygen`)")
        if k in seen:
            raise ValueError(f"the {a} key of {path} is its {seen[k]} key: each role needs "
                             "its own (one arm's controller could sign the other's joint "
                             "states, a viewer with the status key an arm's)")
        seen[k] = a
    for a in arms:
        if keys.get(a) is None:
            what = "status stream (a `status HEX` line)" if a == "status" else f"{a} arm"
            raise ValueError(f"the key file {path} has no key for the {what}")
    return keys
