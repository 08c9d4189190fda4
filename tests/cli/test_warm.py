"""python -m dualarm.cli.warm: every kernel the commands JIT-compile runs once."""

from __future__ import annotations

import dualarm


def test_warm_runs_every_kernel_a_command_compiles(capsys):
    from dualarm.cli.warm import warm
    from dualarm.distance._gjk import gjk
    from dualarm.geometry.links import _radius_grid_kernel
    from dualarm.logs._format import format_rows
    from dualarm.monitor import _kernels as policy

    seconds = warm()
    assert seconds > 0
    assert "numba's cache filled in" in capsys.readouterr().out
    kernels = [_radius_grid_kernel(), gjk]
    info = dualarm.kernel_info()
    if info["policy"] == "jit":  # else the commands run the ahead-of-time loop
        kernels += [policy.policy_step, policy.policy_run, policy.time_check]
    if info["csv"] == "jit":  # else the ahead-of-time formatter
        kernels.append(format_rows)
    for kernel in kernels:
        assert kernel.signatures, kernel.__name__  # compiled (or loaded from the cache)

