"""python -m dualarm.cli.warm: every kernel the commands JIT-compile runs once."""

from __future__ import annotations


def test_warm_runs_every_kernel_a_command_compiles(capsys):
    from dualarm.cli.warm import warm
    from dualarm.distance._gjk import gjk
    from dualarm.geometry.links import _radius_grid
    from dualarm.logs._format import format_rows
    from dualarm.monitor.monitor import _time_check
    from dualarm.monitor.policy import policy_kernel

    seconds = warm()
    assert seconds > 0
    assert "numba's cache filled in" in capsys.readouterr().out
    for kernel in (format_rows, policy_kernel, _time_check, _radius_grid, gjk):
        assert kernel.signatures, kernel.__name__  # compiled (or loaded from the cache)

