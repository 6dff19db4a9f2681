"""Which split each sequence of an SPD root belongs to.

``export-spd`` writes ``splits.json`` (sequence id -> train | dev | test, the split of the
simulator episode it came from, so a test map stays test in its replay). A root without the
file (a downloaded DAIR-V2X tree) is held-out data as a whole: nothing here trains on it, so
every sequence is ``test``.
"""

from __future__ import annotations

import json
from pathlib import Path

from map_sim.dair.format import SpdFormatError, load_json
from map_sim.scenarios import SPLIT_NAMES

SPLITS_FILE = "splits.json"


def write_splits(root: Path, splits: dict[str, str]) -> None:
    (Path(root) / SPLITS_FILE).write_text(json.dumps(dict(sorted(splits.items())), indent=1))


def sequence_splits(root: Path, only: list[str] | None = None) -> dict[str, list[str]]:
    """``{split: sorted sequence ids}`` of the root's sequences (every split present, maybe
    empty), of those in ``only`` where given (each of which must be in the root)."""
    root = Path(root)
    coop_path = root / "cooperative" / "data_info.json"
    rows = load_json(coop_path)
    if not isinstance(rows, list):
        raise SpdFormatError(coop_path, "(root)", "expected a list of frame pairs")
    sequences = sorted({str(r.get("vehicle_sequence", "")) for r in rows if isinstance(r, dict)})
    if only is not None:
        missing = sorted(set(only) - set(sequences))
        if missing:
            raise SpdFormatError(coop_path, "vehicle_sequence", f"sequence {missing[0]} not present ({len(sequences)} sequences in this root)")
        sequences = sorted(set(only))
    path = root / SPLITS_FILE
    assigned = load_json(path) if path.exists() else {s: "test" for s in sequences}
    if not isinstance(assigned, dict):
        raise SpdFormatError(path, "(root)", "expected an object of sequence id -> split")
    out: dict[str, list[str]] = {name: [] for name in SPLIT_NAMES}
    for seq in sequences:
        split = assigned.get(seq)
        if split not in out:
            raise SpdFormatError(path, seq, f"split {split!r}, expected one of {', '.join(SPLIT_NAMES)}")
        out[split].append(seq)
    return out
