"""Which compiled physics kernels a piece of work loads: the warm-up tests ask it in a fresh interpreter.

A kernel's `signatures` are the specialisations this process has loaded (from numba's cache) or
compiled; work after a warm-up that adds one would compile or load it in the middle of a run.
Imported by the tests' subprocess scripts, which run from the repository's root with `tests` on
their path.
"""

from __future__ import annotations

from collections.abc import Callable

from vehicle_model import dynamics, forces, joints, rotors


def loaded() -> dict[str, list[str]]:
    out = {}
    for module in (dynamics, forces, joints, rotors):
        for name, obj in vars(module).items():
            if hasattr(obj, "signatures") and hasattr(obj, "py_func"):
                out[f"{module.__name__}.{name}"] = sorted(str(s) for s in obj.signatures)
    return out


def added_by(work: Callable[[], object]) -> dict[str, list[str]]:
    """The kernels whose loaded specialisations `work` changed, with what they are after it."""
    before = loaded()
    work()
    return {name: signatures for name, signatures in loaded().items() if signatures != before.get(name)}
