"""
The registry of decentralized laws: entry points of the group ``reconfig_insmc.controllers``.

Every law, the built-in ones included (this package's setup.py), is an installed
distribution's entry point ``name = package.module:Class``, found with
:func:`importlib.metadata.entry_points`. A name two distributions register is an error that
names both. A law is loaded (imported) only when it is used (docs/controllers.md).
"""

from __future__ import annotations

from importlib import metadata
from typing import Any, Mapping

from reconfig_insmc.core.law import DecentralizedLaw, GainError, NominalModel, validate_gains

GROUP = "reconfig_insmc.controllers"
#: this package's own distribution: its laws are listed first
OWN_DISTRIBUTION = "reconfig_insmc"


class RegistryError(ValueError):
    """An unknown law, a name registered twice, or an entry point that is not a law."""


_LOADED: dict[str, type] = {}
_FOUND: dict[str, Any] | None = None


def refresh() -> None:
    """Forget what was found and loaded (after a distribution was installed in this process)."""
    global _FOUND
    _FOUND = None
    _LOADED.clear()


def _dist_name(ep) -> str:
    dist = getattr(ep, "dist", None)
    name = getattr(dist, "name", None) or getattr(dist, "metadata", {}).get("Name", "")
    return name or "<unknown distribution>"


def entry_points() -> dict[str, Any]:
    """
    Return the installed laws' entry points by name, this package's first, then by name.

    Raises RegistryError when one name is registered by two distributions (or twice with two
    targets): naming both.
    """
    global _FOUND
    if _FOUND is not None:
        return _FOUND
    found: dict[str, Any] = {}
    for ep in metadata.entry_points(group=GROUP):
        had = found.get(ep.name)
        if had is None:
            found[ep.name] = ep
            continue
        if had.value == ep.value and _dist_name(had) == _dist_name(ep):
            continue  # the same distribution seen twice on sys.path
        raise RegistryError(
            f"law {ep.name!r} is registered twice: by {_dist_name(had)} ({had.value}) and by "
            f"{_dist_name(ep)} ({ep.value}); uninstall one of them"
        )

    def order(name: str):
        return (_dist_name(found[name]).replace("-", "_") != OWN_DISTRIBUTION, name)

    _FOUND = {n: found[n] for n in sorted(found, key=order)}
    return _FOUND


def law_names() -> tuple[str, ...]:
    """Return the names of the installed laws (this package's first)."""
    return tuple(entry_points())


def distribution(name: str) -> str:
    """Return the name of the distribution that registers the law ``name``."""
    return _dist_name(_entry(name))


def _entry(name: str):
    eps = entry_points()
    if name not in eps:
        raise RegistryError(
            f"unknown controller {name!r}; installed: {', '.join(eps) or 'none'}"
        )
    return eps[name]


def law_class(name: str) -> type:
    """Return the class of the law registered as ``name`` (imported once). Raises RegistryError."""
    cls = _LOADED.get(name)
    if cls is not None:
        return cls
    ep = _entry(name)
    try:
        cls = ep.load()
    except Exception as exc:  # a broken plug-in: one line naming it
        raise RegistryError(
            f"controller {name!r} ({ep.value}, from {_dist_name(ep)}) cannot be loaded: "
            f"{type(exc).__name__}: {exc}"
        ) from None
    if not (isinstance(cls, type) and issubclass(cls, DecentralizedLaw)):
        raise RegistryError(
            f"controller {name!r} ({ep.value}, from {_dist_name(ep)}) is not a "
            "reconfig_insmc.core.law.DecentralizedLaw subclass"
        )
    cls.kind = name
    _LOADED[name] = cls
    return cls


def build_law(
    name: str, nominal: NominalModel, gains: Mapping[str, Any], period: float
) -> DecentralizedLaw:
    """Build the law ``name`` for one module from its validated gains (by dotted name)."""
    law = law_class(name)(nominal, gains, period)
    law.kind = name
    return law


def check_law_gains(name: str, gains: Mapping[str, Any], complete: bool = True) -> dict:
    """Return the validated gains of the law ``name`` (:func:`law.validate_gains`)."""
    return validate_gains(law_class(name), gains, complete)


__all__ = [
    "GROUP",
    "GainError",
    "RegistryError",
    "build_law",
    "check_law_gains",
    "distribution",
    "entry_points",
    "law_class",
    "law_names",
]
