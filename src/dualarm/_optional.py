"""Optional dependencies: one way to import them and one message when they are missing.

    pq = require("pyarrow.parquet", extra="logs", what="a Parquet log")
    # without pyarrow -> ImportError: a Parquet log needs pyarrow: pip install "dualarm[logs]"

The message is one line naming what needs the package, the package and the
``pip install "dualarm[EXTRA]"`` that installs it (the extras of pyproject.toml); the
command line prints it as the command's one-line error.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["install_hint", "optional", "require"]


def install_hint(extra: str) -> str:
    """``pip install "dualarm[EXTRA]"``: the command that installs an extra."""
    return f'pip install "dualarm[{extra}]"'


def optional(module: str) -> ModuleType | None:
    """The module ``module`` (dotted name), or None when it (or what it needs) is missing."""
    try:
        return importlib.import_module(module)
    except ImportError:
        return None


def require(module: str, *, extra: str | None, what: str, package: str | None = None,
            install: str | None = None, plural: bool = False) -> ModuleType:
    """Import ``module`` (dotted name) or raise a one-line ImportError.

    Parameters
    ----------
    module : the module to import, e.g. ``"pyarrow.parquet"``
    extra : the dualarm extra that installs it (``"logs"``, ``"urdf"``, ...), or None
        with ``install``
    what : what needs it, e.g. ``"a Parquet log"`` (the start of the message)
    package : the name shown (default: the first part of ``module``)
    install : the install command (default: ``pip install "dualarm[EXTRA]"``)
    plural : ``what`` is plural ("figures need", not "figures needs")

    Raises
    ------
    ImportError
        ``"{what} needs {package}: {install}"`` ("need" if ``plural``), with ``name``
        set to the module that could not be imported (no chained traceback).
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        shown = package or module.split(".")[0]
        hint = install or install_hint(extra or "all")
        verb = "need" if plural else "needs"
        err = ImportError(f"{what} {verb} {shown}: {hint}", name=exc.name or module)
    raise err from None
