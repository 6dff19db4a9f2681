"""Result files: ``episodes.jsonl`` (one line per finished episode, appended and flushed as
it ends), ``run.json`` (what the directory's episodes were run with) and ``summary.json``
(aggregates plus everything needed to trace and reproduce the numbers).

A results directory holds one run: one scenario, one policy (by content, for checkpoints) and
one run config. Resuming it keeps every valid episode line and reruns the rest; a directory
of another run is refused, naming what differs, rather than mixed in.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
from importlib import metadata
from pathlib import Path

from map_sim.events import Termination
from map_sim.metrics.aggregate import METRICS  # importing aggregate registers every metric
from map_sim.metrics.registry import METRIC_VERSION

VERSIONED_PACKAGES = ("map-sim", "highway-env", "gymnasium", "numpy", "shapely", "scipy", "torch", "ray")
RUN_FIELDS = ("scenario", "policy", "checkpoint_sha256", "config_hash")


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


def comparable_summary(summary: dict) -> dict:
    """``summary`` without what legitimately differs between two runs of the same episodes:
    wall-clock metrics, the executor that ran them and package versions."""
    timing = {m.aggregate_name for m in METRICS.values() if m.timing}
    out = {k: v for k, v in summary.items() if k not in ("executor", "versions", "wall_s")}
    out["metrics"] = {k: v for k, v in summary["metrics"].items() if k not in timing}
    out["by_command"] = {
        c: {**g, "metrics": {k: v for k, v in g["metrics"].items() if k not in timing}}
        for c, g in summary.get("by_command", {}).items()
    }
    return out


class EpisodeFileError(ValueError):
    """An existing results directory that cannot be resumed (the message names file and line)."""


def check_record(record: object, where: str) -> dict:
    """``record`` if it is a well-formed episode line, else EpisodeFileError naming ``where``
    (``FILE:LINE``) and the field."""
    if not isinstance(record, dict):
        raise EpisodeFileError(f"{where}: not an episode record (a JSON object)")
    for name in RUN_FIELDS[:2]:
        if not isinstance(record.get(name), str):
            raise EpisodeFileError(f"{where}: field {name!r} missing or not a string")
    seed = record.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise EpisodeFileError(f"{where}: field 'seed' must be an integer >= 0, got {seed!r}")
    if record.get("termination") not in set(Termination):
        raise EpisodeFileError(
            f"{where}: field 'termination' must be one of {', '.join(Termination)}, got {record.get('termination')!r}"
        )
    metrics = record.get("metrics")
    if not isinstance(metrics, dict):
        raise EpisodeFileError(f"{where}: field 'metrics' missing or not an object")
    for name, metric in METRICS.items():
        value = metrics.get(name)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise EpisodeFileError(f"{where}: field 'metrics.{name}' must be a finite number, got {value!r}")
        if metric.kind == "rate" and not 0.0 <= value <= 1.0:
            raise EpisodeFileError(f"{where}: field 'metrics.{name}' = {value!r} is a rate outside [0, 1]")
    return record


def read_run_file(path: Path) -> dict:
    """A results directory's ``run.json``; EpisodeFileError naming it where it is not a run
    description (not JSON, or not an object)."""
    try:
        run = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise EpisodeFileError(f"{path}: not a run description ({exc})") from None
    if not isinstance(run, dict):
        raise EpisodeFileError(f"{path}: not a run description")
    return run


@dataclasses.dataclass(frozen=True)
class EpisodeLines:
    """What an ``episodes.jsonl`` holds: its valid ``records`` with their 1-based file ``lines``,
    notes on what was ``recovered`` (a last line cut short), and whether the file ends a line
    (``complete``)."""

    records: list[dict]
    lines: list[int]
    recovered: list[str]
    complete: bool


def read_episodes(path: Path) -> EpisodeLines:
    """Every episode record of ``path``, each checked by ``check_record``; reads only. A last
    line cut short by a kill is left out (its episode is not finished); any other bad line
    raises EpisodeFileError naming the file and line."""
    text = Path(path).read_bytes().decode("utf-8", errors="replace")
    numbered = [(n, line) for n, line in enumerate(text.split("\n"), 1) if line.strip()]
    records, lines, recovered = [], [], []
    for position, (n, line) in enumerate(numbered):
        where = f"{path}:{n}"
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            if position == len(numbered) - 1:  # an append cut short by a kill: rerun that episode
                recovered.append(f"{where}: incomplete last line dropped; its episode runs again")
                continue
            raise EpisodeFileError(f"{where}: not an episode record ({exc.msg})") from None
        records.append(check_record(record, where))
        lines.append(n)
    return EpisodeLines(records, lines, recovered, text.endswith("\n"))


class EpisodeWriter:
    """Appends one JSON line per episode to ``DIR/episodes.jsonl``, flushed and synced at once.

    ``run`` (scenario, policy label, checkpoint hash, config hash and the config itself) is
    what this directory's episodes must share; it is written to ``DIR/run.json``. Opening an
    existing directory validates every line: a last line cut short by a kill is dropped (and
    reported in ``recovered``) so its episode runs again; any other bad line, a duplicated
    seed, or episodes of another run raise EpisodeFileError.
    """

    def __init__(self, out_dir: Path, run: dict) -> None:
        self.dir = Path(out_dir)
        self.path = self.dir / "episodes.jsonl"
        self.run = run
        self.recovered: list[str] = []
        self.records: list[dict] = []
        self.dir.mkdir(parents=True, exist_ok=True)
        self._check_run_file()
        if self.path.exists():
            self._load()
        tmp = self.dir / "run.json.tmp"
        tmp.write_text(json.dumps(run, indent=2))
        tmp.replace(self.dir / "run.json")

    def _check_run_file(self) -> None:
        path = self.dir / "run.json"
        if not path.exists():
            return
        try:
            old = read_run_file(path)
        except EpisodeFileError as exc:
            raise EpisodeFileError(f"{exc}; choose another --out") from None
        diff = _differences(old, self.run)
        if diff:
            raise EpisodeFileError(f"{self.dir} holds episodes of another run ({diff}); choose another --out")

    def _load(self) -> None:
        episodes = read_episodes(self.path)
        self.recovered.extend(episodes.recovered)
        seen: dict[int, int] = {}
        want = tuple(self.run.get(k) for k in RUN_FIELDS)
        for n, record in zip(episodes.lines, episodes.records):
            where = f"{self.path}:{n}"
            key = (record["scenario"], record["policy"], record.get("checkpoint_sha256"), record.get("config_hash"))
            if key != want:
                raise EpisodeFileError(
                    f"{where}: an episode of another run ({_differences(dict(zip(RUN_FIELDS, key)), self.run)}); "
                    "choose another --out"
                )
            if record["seed"] in seen:
                raise EpisodeFileError(f"{where}: seed {record['seed']} is recorded twice (also line {seen[record['seed']]})")
            seen[record["seed"]] = n
            self.records.append(record)
        if self.recovered or not episodes.complete:
            # Rewrite whole lines only, so the next append starts on a fresh line.
            tmp = self.path.with_suffix(".jsonl.tmp")
            tmp.write_text("".join(json.dumps(r) + "\n" for r in self.records))
            tmp.replace(self.path)

    @property
    def done_seeds(self) -> set[int]:
        return {int(r["seed"]) for r in self.records}

    def append(self, record: dict) -> None:
        with self.path.open("a") as fh:
            fh.write(json.dumps(record) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        self.records.append(record)


def _differences(old: dict, new: dict) -> str:
    """What differs between two run descriptions, e.g. ``config.time_limit_s 0.1 -> None``."""
    out = []
    for key in RUN_FIELDS:
        if old.get(key) != new.get(key):
            if key == "config_hash" and isinstance(old.get("config"), dict) and isinstance(new.get("config"), dict):
                diffs = config_differences(old["config"], new["config"]) or [("(hash only)", old.get(key), new.get(key))]
                out += [f"config.{k} {a!r} here, {b!r} now" for k, a, b in diffs]
            else:
                out.append(f"{key} {old.get(key)!r} here, {new.get(key)!r} now")
    return "; ".join(out)


def config_differences(a: dict, b: dict, prefix: str = "") -> list[tuple[str, object, object]]:
    """(dotted key, a's value, b's value) of every leaf where two nested config dicts differ."""
    out = []
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k), b.get(k)
        if isinstance(x, dict) and isinstance(y, dict):
            out += config_differences(x, y, f"{prefix}{k}.")
        elif x != y:
            out.append((f"{prefix}{k}", x, y))
    return out


def write_summary(out_dir: Path, summary: dict) -> Path:
    """Write ``summary.json`` atomically (a crash never leaves half a file)."""
    path = Path(out_dir) / "summary.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({**summary, "metric_version": METRIC_VERSION, "versions": package_versions()}, indent=2))
    tmp.replace(path)
    return path
