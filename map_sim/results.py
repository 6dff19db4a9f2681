"""Result files: ``episodes.jsonl`` (one line per finished episode, appended as it ends) and
``summary.json`` (aggregates plus everything needed to trace and reproduce the numbers)."""

from __future__ import annotations

import dataclasses
import json
import platform
from importlib import metadata
from pathlib import Path

from map_sim.metrics.registry import METRIC_VERSION

VERSIONED_PACKAGES = ("map-sim", "highway-env", "gymnasium", "numpy", "shapely", "scipy")


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def config_dict(config: object) -> dict:
    """A frozen-dataclass config as plain JSON-able data."""
    return json.loads(json.dumps(dataclasses.asdict(config), default=float))


class EpisodeFileError(ValueError):
    """An existing episodes.jsonl that cannot be resumed."""


class EpisodeWriter:
    """Appends one JSON line per episode to ``DIR/episodes.jsonl`` and flushes it at once.

    An existing file from the same scenario and policy is resumed: its seeds are reported by
    ``done_seeds`` and kept. A file from another run is refused rather than mixed in.
    """

    def __init__(self, out_dir: Path, scenario: str, policy: str) -> None:
        self.path = Path(out_dir) / "episodes.jsonl"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.records: list[dict] = []
        if self.path.exists():
            for n, line in enumerate(self.path.read_text().splitlines(), 1):
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                    key = (rec["scenario"], rec["policy"])
                except (json.JSONDecodeError, KeyError, TypeError) as exc:
                    raise EpisodeFileError(f"{self.path}:{n}: not an episode record ({exc})") from None
                if key != (scenario, policy):
                    raise EpisodeFileError(
                        f"{self.path} holds {key[1]} on {key[0]}, not {policy} on {scenario}; choose another --out"
                    )
                self.records.append(rec)

    @property
    def done_seeds(self) -> set[int]:
        return {int(r["seed"]) for r in self.records}

    def append(self, record: dict) -> None:
        with self.path.open("a") as fh:
            fh.write(json.dumps(record) + "\n")
            fh.flush()
        self.records.append(record)


def write_summary(out_dir: Path, summary: dict) -> Path:
    """Write ``summary.json`` atomically (a crash never leaves half a file)."""
    path = Path(out_dir) / "summary.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({**summary, "metric_version": METRIC_VERSION, "versions": package_versions()}, indent=2))
    tmp.replace(path)
    return path
