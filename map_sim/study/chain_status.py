"""Where a DAgger chain's working directory stands (``map-sim chain-status``): per round, its
collections (complete, partly written, or not there), its training (finished, the epochs of an
unfinished one done so far, or not started), and what the checkpoint's own record says (train
samples, validation L2 of its last epoch, training minutes, sha256).

Read from the directory alone: the recipe pinned in ``recipe.json`` (``recipe.pin_workdir``),
each collection's ``meta.json`` and marker, and each checkpoint's safetensors metadata (read
with numpy, so this module needs no torch).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from map_sim.checkpoint_metadata import info_record
from map_sim.policy import file_sha256
from map_sim.study.recipe import (COMPLETE, PIN, collection_dir, recorded_seconds, round_checkpoint, round_finished,
                                  round_kept)


@dataclass(frozen=True)
class CollectionStatus:
    """``state``: "complete", "partial" (``written`` of ``episodes`` flushed to disk so far:
    an unfinished collection is collected again from scratch) or "missing"."""

    name: str
    episodes: int
    state: str
    written: int

    def __str__(self) -> str:
        if self.state == "complete":
            return self.name
        return f"{self.name} (partial, {self.written}/{self.episodes})" if self.state == "partial" else f"{self.name} (missing)"


@dataclass(frozen=True)
class RoundStatus:
    """Round ``round``'s collections and training: ``state`` "finished" (marked), "training"
    (``epochs_done`` of ``epochs`` saved, resumable) or "waiting"; ``val_l2_m`` the validation
    L2 avg (m) of the last saved epoch, ``train_min`` its training minutes (the marker's, else
    the last epoch's elapsed time), ``sha256`` the checkpoint file's; None where not there.
    ``train_on``: the collections a round that collects nothing trains on (``Round.train_on``),
    empty for one that trains on everything so far."""

    round: int
    collections: tuple[CollectionStatus, ...]
    epochs: int
    fine_tune: bool
    state: str
    epochs_done: int
    train_samples: int | None
    val_l2_m: float | None
    train_min: float | None
    sha256: str | None
    train_on: tuple[str, ...] = ()


def collection_status(out: Path, name: str, episodes: int) -> CollectionStatus:
    if (out / COMPLETE).exists():
        return CollectionStatus(name, episodes, "complete", episodes)
    try:
        written = len(json.loads((out / "meta.json").read_text()).get("seeds", []))
    except (OSError, json.JSONDecodeError):
        return CollectionStatus(name, episodes, "partial" if out.exists() else "missing", 0)
    return CollectionStatus(name, episodes, "partial", written)


def chain_status(workdir: Path, shared_data: Path | None = None) -> tuple[dict, list[RoundStatus]]:
    """The pinned run (``recipe.json``) and every round's status; ``shared_data`` where round
    0's expert collections live when not in ``workdir/data`` (a study's ``train/expert-data``)."""
    workdir = Path(workdir)
    pin_path = workdir / PIN
    try:
        pin = json.loads(pin_path.read_text())
        rounds = pin["recipe"]["rounds"]
    except FileNotFoundError:
        raise FileNotFoundError(f"{pin_path}: no such file; not a chain's working directory (map-sim chain --out)") from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{pin_path}: not a recipe pin ({exc})") from None
    out = []
    for k, rnd in enumerate(rounds):
        collections = tuple(
            collection_status(collection_dir(workdir, k, c["name"], shared_data), c["name"], c["episodes"])
            for c in rnd["collections"]
        )
        path, marker = round_checkpoint(workdir, k), round_finished(workdir, k)
        info = info_record(path) if path.exists() else {}
        history = info.get("history") or []
        last = history[-1] if history else {}
        finished = round_kept(workdir, k)  # the recipe's own rule: a replaced checkpoint is refused, naming it
        seconds = recorded_seconds(marker, "train_s") if finished else None
        seconds = seconds if seconds is not None else last.get("elapsed_s")
        out.append(RoundStatus(
            round=k,
            collections=collections,
            epochs=rnd["epochs"],
            fine_tune=bool(rnd.get("fine_tune")),
            state="finished" if finished else "training" if path.exists() else "waiting",
            epochs_done=len(history),
            train_samples=info.get("train_samples"),
            val_l2_m=last.get("l2_avg_m"),
            train_min=None if seconds is None else seconds / 60,
            sha256=file_sha256(path) if path.exists() else None,
            train_on=tuple(rnd.get("train_on", ())),
        ))
    return pin, out
