"""The public API: explicit, sorted, importable, and documented."""

import importlib

import dualarm

SUBPACKAGES = ("dualarm", "dualarm.service")


def test_all_is_unique_and_sorted_in_ruff_style():
    """Constants, then classes, then functions, each alphabetical (ruff RUF022)."""
    names = list(dualarm.__all__)
    assert len(names) == len(set(names))

    def kind(n):
        return 0 if n.isupper() else 1 if n[:1].isupper() else 2

    assert names == sorted(names, key=lambda n: (kind(n), n))


def test_every_name_in_all_exists_and_is_documented():
    for modname in SUBPACKAGES:
        mod = importlib.import_module(modname)
        for name in mod.__all__:
            obj = getattr(mod, name)
            if callable(obj):
                assert obj.__doc__, f"{modname}.{name} has no docstring"


def test_public_names_not_in_all_are_modules_only():
    """Everything public at the top level is either in __all__ or a submodule."""
    import types

    public = {n for n in vars(dualarm) if not n.startswith("_")}
    extra = {n for n in public - set(dualarm.__all__)
             if not isinstance(getattr(dualarm, n), types.ModuleType)}
    assert extra == set()


def test_the_names_other_programs_use_stay():
    from dualarm import Arm, DualArmSystem, segment_distance  # noqa: F401

    system = DualArmSystem.paper()
    for attr in ("left", "right", "base_left", "base_right", "radius", "threshold"):
        assert hasattr(system, attr)
