"""Entry-point lookup shared by the scenario and policy registries."""

from __future__ import annotations

from functools import lru_cache
from importlib.metadata import EntryPoint, entry_points


class UnknownNameError(LookupError):
    """A name not in a registry; the message lists the valid names."""


def unknown_name_error(kind: str, name: str, valid: list[str]) -> UnknownNameError:
    return UnknownNameError(f"unknown {kind} {name!r}; valid: {', '.join(valid) or '(none)'}")


@lru_cache(maxsize=None)
def _group(group: str) -> dict[str, EntryPoint]:
    found: dict[str, EntryPoint] = {}
    for ep in entry_points(group=group):
        if ep.name in found and found[ep.name].value != ep.value:
            raise RuntimeError(f"{group}: {ep.name!r} registered twice ({found[ep.name].value}, {ep.value})")
        found[ep.name] = ep
    return found


def entry_point_names(group: str) -> list[str]:
    return sorted(_group(group))


def load_entry_point(group: str, name: str) -> object:
    """Import and return the object registered as ``name`` (imports lazily, on request)."""
    eps = _group(group)
    if name not in eps:
        raise unknown_name_error(group.rsplit(".", 1)[-1].rstrip("s"), name, sorted(eps))
    return eps[name].load()
