"""Validators for the public edge. Each raises ValueError naming the argument."""

from __future__ import annotations

import numpy as np

from dualarm._tolerances import TOL


def as_real_array(x: object, name: str, *, what: str = "") -> np.ndarray:
    """Return ``x`` as a float64 array of real numbers: integers and floats are taken;
    complex numbers, text, booleans and objects that are not numbers raise ValueError
    naming ``name`` (NumPy would drop an imaginary part with a warning, or read ``"0"`` as
    0). ``what``, e.g. ``", shape (..., 7), rad"``, ends the message."""
    try:
        arr = x if isinstance(x, np.ndarray) else np.asarray(x)
    except (TypeError, ValueError) as exc:   # ragged nested lists
        raise ValueError(f"Expected `{name}` to be numeric (real numbers{what}), got "
                         f"{type(x).__name__}") from exc
    kind = arr.dtype.kind
    if kind == "O" and all(isinstance(v, (int, float, np.integer, np.floating))
                           and not isinstance(v, bool) for v in arr.flat):
        kind = "f"
    if kind not in "iuf":
        got = ("objects that are not all numbers" if arr.dtype.kind == "O"
               else f"{arr.dtype.name} values")
        raise ValueError(f"Expected `{name}` to be numeric (real numbers{what}), got {got}")
    return arr.astype(np.float64, copy=False)


def check_finite_array(x: object, name: str, *, last: tuple[int, ...] | None = None,
                       ndim: int | None = None) -> np.ndarray:
    """Return ``x`` as a float64 array; raise if its trailing shape or values are wrong.

    ``last`` is the required trailing shape (e.g. ``(7,)`` or ``(4, 4)``); ``ndim`` an exact
    number of dimensions.
    """
    arr = as_real_array(x, name)
    if last is not None:
        k = len(last)
        if arr.ndim < k or arr.shape[arr.ndim - k:] != tuple(last):
            want = "(..., " + ", ".join(map(str, last)) + ")"
            if ndim == k:
                want = "(" + ", ".join(map(str, last)) + ")"
            raise ValueError(f"Expected `{name}` to have shape {want}, got {arr.shape}")
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"Expected `{name}` to have {ndim} dimension(s), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` contains NaN or inf")
    return arr


def check_rigid_transform(T: object, name: str) -> np.ndarray:
    """Return ``T`` as a (4, 4) float64 rigid transform, or raise ValueError."""
    arr = check_finite_array(T, name, last=(4, 4), ndim=2)
    R = arr[:3, :3]
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=TOL.rigid, rtol=0.0):
        raise ValueError(f"Expected `{name}` to have last row [0, 0, 0, 1], got {arr[3].tolist()}")
    err = np.abs(R.T @ R - np.eye(3)).max()
    det = float(np.linalg.det(R))
    if err > TOL.rigid or abs(det - 1.0) > TOL.rigid:
        raise ValueError(
            f"Expected `{name}` to be a rigid transform (orthonormal rotation, det +1), "
            f"got |R^T R - I| = {err:.3g}, det R = {det:.6g}"
        )
    return arr


def check_nonnegative(x: object, name: str) -> float:
    """Return ``x`` as a finite float >= 0, or raise ValueError."""
    try:
        v = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Expected `{name}` to be a number, got {x!r}") from exc
    if not np.isfinite(v) or v < 0.0:
        raise ValueError(f"Expected `{name}` to be finite and >= 0, got {v}")
    return v


def split_hostport(text: object, name: str) -> tuple[str, int]:
    """``"HOST:PORT"`` (IPv6 as ``[::1]:PORT``) -> (host, port); ValueError naming ``name``
    for a value without a port, with an empty host, or a port outside 0..65535."""
    t = str(text).strip()
    if t.startswith("["):
        host, _, rest = t[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    else:
        host, _, port = t.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{name} expects HOST:PORT, got {text!r}") from None
    if not host:
        raise ValueError(f"{name} expects HOST:PORT, got {text!r}: the host is empty (e.g. "
                         f"127.0.0.1:{p})")
    if not 0 <= p < 65536:
        raise ValueError(f"{name} expects HOST:PORT with a port in 0..65535, got {text!r}")
    return host, p
