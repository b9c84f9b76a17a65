"""The compiled kernels: their registry, and loading them before use.

Every numba kernel of the project is compiled at install (``make install`` calls
:func:`load_all`, ``cache=True``: once per machine) and afterwards loaded from numba's cache,
about 15-35 ms per kernel (reading its index, unpickling the object code, linking it; the first
load of a process also sets up numba's code generator, ~0.1-0.25 s) on top of numba's own import
(~0.4 s). A command that never runs a filter or projects a point (rig checks, inspection, the
CLI's help) pays none of it: nothing imports :mod:`fusion._kernels` at module level but
:func:`kernels`. A run loads only the groups its filter and rig need (:func:`groups_for`,
:func:`load`): a replay of the Sensor Unit alone skips the several-bodies kernels. The console
loads every group (:func:`load_all`, via :func:`fusion.tracker.warm_up`) before the device opens,
so that a filter or rig switched at run time never loads or compiles on the fusion thread.
A kernel that a run calls outside its groups is loaded by numba on its first call: slower once,
never a different result.

The registry: a group is a name and one or more ``(module, function)`` warm-ups, each calling its
kernels once on small arguments of exactly the types the callers pass (same dtypes, dimensions,
contiguity: a different type is a new signature, compiled; see :func:`kernels`). To add a kernel, call it in the warm-up
of its group (``tests/fusion/test_jit.py`` fails when a run uses a kernel signature that
:func:`load_all` did not load); to add a group, :func:`register` it below and say in
:func:`groups_for` which runs need it.

Set ``NUMBA_DISABLE_JIT=1`` to run the same kernels as plain Python (the readable reference the
equivalence tests use).
"""
from __future__ import annotations

import importlib
from types import ModuleType

#: group -> [(module, warm-up function)], in loading order
GROUPS: dict[str, list[tuple[str, str]]] = {}
_loaded: set[str] = set()
_kernels: ModuleType | None = None


def register(group: str, module: str, function: str) -> None:
    """Add the warm-up ``module.function`` (called with no argument) to ``group``."""
    entries = GROUPS.setdefault(group, [])
    if (module, function) not in entries:
        entries.append((module, function))
        _loaded.discard(group)


# the inertial filters' step: prediction, pixel rows, update, retraction, gating, covariance views
register("filter", "fusion._kernels", "warm_filter")
# the tracker's compiled per-sample and per-frame calls on an inertial filter (fusion._track_kernels)
register("filter", "fusion._track_kernels", "warm_up")
# a replay's IMU run between two camera frames in one call (fusion._batch_kernels, Tracker.run_arrays)
register("filter", "fusion._batch_kernels", "warm_up")
# the filters' entry points no tracker step calls (discretise, measure, the retraction alone)
register("filter-spec", "fusion._kernels", "warm_filter_spec")
# the 3-D point measurements of the indirect filter (riekf-indirect)
register("points", "fusion._kernels", "warm_points")
# the camera model (fusion.camera.project: optical poses, initialisation, calibration)
register("camera", "fusion._kernels", "warm_camera")
# every tracker: association, assignment, pixel-noise fits, residuals and tips of a track
register("track", "fusion.tracker", "warm_track")
register("track", "fusion._nav_kernels", "warm_track")
# several bodies: optical-only tools, relative poses (fusion.body_filter, fusion.relative)
register("bodies", "fusion._nav_kernels", "warm_bodies")
# a whole recording's bytes -> arrays (sensor._decode_kernels: replays, not the live port)
register("decode", "sensor._decode_kernels", "warm_up")
# the replay CSV's number formatter (pipeline._csv_kernels: C's %.10g / %.6g, exactly rounded)
register("csv", "pipeline._csv_kernels", "warm_up")


def groups_for(filter_name: str, n_bodies: int = 1) -> tuple[str, ...]:
    """The groups a tracker with filter ``filter_name`` on a rig of ``n_bodies`` bodies calls."""
    groups = ["camera", "track"]
    if filter_name != "optical":
        groups.append("filter")
    if filter_name == "riekf-indirect":
        groups.append("points")
    if n_bodies > 1:
        groups.append("bodies")
    return tuple(groups)


def load(*groups: str) -> None:
    """Load (compile, the first time on a machine) the kernels of ``groups`` now, once per process."""
    for g in groups:
        if g in _loaded:
            continue
        if g not in GROUPS:
            raise ValueError(f"unknown kernel group {g!r} (known: {', '.join(GROUPS)})")
        for module, function in GROUPS[g]:
            getattr(importlib.import_module(module), function)()
        _loaded.add(g)


def load_all() -> None:
    """Load every registered kernel (the console before its device opens; ``make install``)."""
    load(*GROUPS)


def loaded() -> frozenset[str]:
    """The groups loaded in this process."""
    return frozenset(_loaded)


_ALL_KERNELS = ("filter", "filter-spec", "points", "camera")


def kernels(*groups: str) -> ModuleType:
    """:mod:`fusion._kernels`, imported, with ``groups`` loaded (default: all of its groups).

    Every caller asks for its groups before its first call (the filters ``filter``, the camera
    model ``camera``): loading then calls each kernel with exactly the argument types of the
    callers, so the compiled signature a call resolves to does not depend on what ran before
    in the process. (numba dispatches a call to any compiled signature its arguments convert
    to; had a test first compiled a kernel for strided arrays, a later call with contiguous
    ones would run that code and its last digits could differ.)"""
    global _kernels
    groups = groups or _ALL_KERNELS
    if _kernels is not None and _loaded.issuperset(groups):
        return _kernels
    load(*groups)
    if _kernels is None:
        _kernels = importlib.import_module("fusion._kernels")  # lazy: start time (numba's import)
    return _kernels


def warm_up() -> bool:
    """Load every kernel of :mod:`fusion._kernels` (the groups ``filter``, ``filter-spec``,
    ``points``, ``camera``)."""
    kernels()
    return True
