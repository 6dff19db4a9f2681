"""Expert demonstrations as training samples: recorded closed loop, stored as memory-mappable
shards of numpy arrays. One sample per planner call.

Layout of ``DIR``::

    meta.json                 fields, shapes, grid, channels, scenario, seeds, split rule
    shard-00000/NAME.npy      one array per field, first axis = sample
    shard-00001/...

Fields (N samples, F = 10 future steps at 0.5 s, K obstacles, ego frame of the sample's time):

    bev_bits       (N, C, H, W/8) uint8   np.packbits of the BEV raster > 0 along W (collected with
                                          V2X: with the received messages fused in, meta "v2x")
    mask_bits      (N, 4, H, W/8) uint8   packed map masks: drivable, divider, crosswalk, boundary
    ego_status     (N, 5) float32         speed, accel_lon, accel_lat, yaw_rate, heading
    command        (N,) int64             0 right, 1 left, 2 forward
    future_xy      (N, F, 2) float32      the expert's executed positions at t + 0.5 … 5 s, m
    future_yaw     (N, F) float32         its headings there, rad (ego frame)
    future_valid   (N, F) bool            False past the episode's end
    obstacles      (N, F, K, 5) float32   x, y, yaw, length, width of the K agents nearest the
                                          future ego position at each future step
    obstacles_valid(N, F, K) bool
    episode_seed   (N,) int64             the episode each sample came from (split key)
    time_s         (N,) float32           simulation time of the sample

Bits are unpacked with ``np.unpackbits(bits, axis=-1)`` (values 0/1). The split is by
episode: seeds with ``seed % 10 == 9`` are validation, the rest training.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from map_sim.geometry import to_local, wrap_angle
from map_sim.observe.map_mask import MAP_LAYERS
from map_sim.policy import Policy
from map_sim.sinks import EpisodeSink
from map_sim.types import PLAN_DT, PLAN_STEPS, EpisodeLog, Observation
from map_sim.v2x.fusion import fused_bev

MAX_OBSTACLES = 16
SHARD_SAMPLES = 2048
FORMAT_VERSION = 1
FIELDS = (
    "bev_bits",
    "mask_bits",
    "ego_status",
    "command",
    "future_xy",
    "future_yaw",
    "future_valid",
    "obstacles",
    "obstacles_valid",
    "episode_seed",
    "time_s",
)


def is_validation(seed: int) -> bool:
    """The split rule: one episode in ten, by seed."""
    return seed % 10 == 9


class SampleCollector(EpisodeSink):
    """A sink that turns one episode into training samples (``result()``: the field arrays).

    It keeps every observation with ground truth (the map masks are a training target). With
    a ``labeller`` (the expert) it also asks it for its plan at each observation the driver
    saw: DAgger-style labels from the states the driver visits; the driver itself, a policy
    like any other, never sees the ground truth given to the labeller. Without one the
    targets are the future the driver executed.
    """

    needs_privileged = True

    def __init__(self, labeller: Policy | None = None) -> None:
        self.labeller = labeller
        self.observations: list[Observation] = []
        self.labels: list[np.ndarray] = []
        self.samples: dict[str, np.ndarray] | None = None

    def on_reset(self, context, world) -> None:
        self.observations, self.labels, self.samples = [], [], None
        if self.labeller is not None:
            self.labeller.reset(context.seed)

    def on_observation(self, observation: Observation) -> None:
        self.observations.append(observation)
        if self.labeller is not None:
            self.labels.append(np.asarray(self.labeller.act(observation).waypoints, np.float32))

    def on_end(self, log: EpisodeLog) -> None:
        self.samples = samples_from_episode(log, self.observations, self.labels if self.labeller else None)

    def result(self) -> dict[str, np.ndarray] | None:
        return self.samples


def samples_from_episode(
    log: EpisodeLog, observations: list[Observation], labels: list[np.ndarray] | None = None
) -> dict[str, np.ndarray]:
    """Training samples of one episode: each observation paired with the future the expert
    actually drove (from the log), in the observation's ego frame; or, given ``labels``, with
    the expert's plan for that observation (all steps valid, headings along the plan)."""
    times = log.times
    ego = log.ego
    agents = log.agents
    future_idx, future_valid = log.future_steps
    out: dict[str, list] = {k: [] for k in FIELDS}
    for n, obs in enumerate(observations):
        k0 = int(np.argmin(np.abs(times - obs.time)))
        origin, heading = ego[k0, :2], ego[k0, 2]
        idx_c = future_idx[k0]
        if labels is None:
            fut, valid = log.ego_future[k0], future_valid[k0]  # (F, 2), (F,)
            fut_yaw = wrap_angle(ego[idx_c, 2] - heading)
        else:
            fut = labels[n].astype(float)
            d = np.diff(np.concatenate([np.zeros((1, 2)), fut]), axis=0)
            fut_yaw = np.where(np.linalg.norm(d, axis=1) > 1e-3, np.arctan2(d[:, 1], d[:, 0]), 0.0)
            valid = np.ones(PLAN_STEPS, dtype=bool)
        # Agents at each future step, nearest the future ego position first.
        a_xy = to_local(agents.xy[idx_c], origin, heading)  # (F, A, 2)
        dist = np.where(agents.valid[idx_c], np.linalg.norm(a_xy - fut[:, None], axis=-1), np.inf)
        order = np.argsort(dist, axis=1)[:, :MAX_OBSTACLES]  # (F, K)
        rows = np.arange(PLAN_STEPS)[:, None]
        obstacles = np.concatenate(
            [
                a_xy[rows, order],
                wrap_angle(agents.heading[idx_c][rows, order] - heading)[..., None],
                agents.length[idx_c][rows, order][..., None],
                agents.width[idx_c][rows, order][..., None],
            ],
            axis=-1,
        )
        obs_valid = np.isfinite(dist[rows, order]) & valid[:, None]
        masks = obs.privileged.map_masks
        out["bev_bits"].append(np.packbits(fused_bev(obs) > 0, axis=-1))  # the BEV itself without V2X
        out["mask_bits"].append(np.packbits(masks > 0, axis=-1))
        out["ego_status"].append(obs.can_bus.vector())
        out["command"].append(obs.command)
        out["future_xy"].append(fut.astype(np.float32))
        out["future_yaw"].append(fut_yaw.astype(np.float32))
        out["future_valid"].append(valid)
        out["obstacles"].append(np.where(obs_valid[..., None], obstacles, 0.0).astype(np.float32))
        out["obstacles_valid"].append(obs_valid)
        out["episode_seed"].append(log.context.seed)
        out["time_s"].append(obs.time)
    dtypes = {"command": np.int64, "episode_seed": np.int64, "time_s": np.float32}
    return {k: np.asarray(v, dtype=dtypes.get(k)) for k, v in out.items()}


class ShardWriter:
    """Buffers samples and writes them as shards of at most SHARD_SAMPLES samples."""

    def __init__(self, out_dir: Path, meta: dict) -> None:
        self.out_dir = Path(out_dir)
        if (self.out_dir / "meta.json").exists():
            raise FileExistsError(f"{self.out_dir / 'meta.json'} exists: collect into a new --out directory")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.meta = {**meta, "format_version": FORMAT_VERSION, "fields": list(FIELDS), "shards": [], "seeds": []}
        self._buffer: list[dict[str, np.ndarray]] = []
        self._buffered = 0

    def add(self, samples: dict[str, np.ndarray], seed: int) -> None:
        self._buffer.append(samples)
        self._buffered += len(samples["command"])
        self.meta["seeds"].append(int(seed))
        if self._buffered >= SHARD_SAMPLES:
            self.flush()

    def flush(self) -> None:
        if not self._buffer:
            self._write_meta()
            return
        name = f"shard-{len(self.meta['shards']):05d}"
        shard = self.out_dir / name
        shard.mkdir()
        arrays = {k: np.concatenate([b[k] for b in self._buffer]) for k in FIELDS}
        for k, v in arrays.items():
            np.save(shard / f"{k}.npy", v)
        self.meta["shards"].append({"name": name, "samples": int(len(arrays["command"]))})
        self._buffer, self._buffered = [], 0
        self._write_meta()

    def _write_meta(self) -> None:
        # meta.json is rewritten after every shard, so an interrupted collection stays readable.
        (self.out_dir / "meta.json").write_text(json.dumps(self.meta, indent=2))


LABELLERS = ("expert", "expert-commit")  # the privileged planners whose plans label a driver's states


def check_labeller(name: str) -> None:
    """Refuse a labeller not in ``LABELLERS`` (ValueError naming the valid ones)."""
    if name not in LABELLERS:
        raise ValueError(f"unknown labeller {name!r}; valid: {', '.join(LABELLERS)}")


def collect(
    scenario: str,
    episodes: int,
    seed: int,
    out_dir: Path,
    executor=None,
    config=None,
    on_episode: Callable[[int, int], None] | None = None,
    driver: str = "expert",
    driver_checkpoint: Path | None = None,
    retries: int = 0,
    allow_test_split: bool = False,
    labeller: str = "expert",
) -> dict:
    """Record ``episodes`` episodes (seeds seed … seed+N-1) into ``out_dir`` on ``executor``
    (default: in this process), in seed order whatever order they finish in.

    Seeds of the scenario's ``test`` split are refused (ValueError) unless
    ``allow_test_split``; the split counts and the override are recorded in ``meta.json``.

    ``driver`` "expert": the expert drives and its executed future is the target. Any other
    registered policy (with ``driver_checkpoint``'s weights if given): that policy drives and
    the ``labeller``'s plan at each visited state is the target (DAgger-style; "expert", or
    "expert-commit", the expert that keeps going once it has started). An episode that
    still fails after ``retries`` is left out and listed in ``meta.json``'s ``failed``. The
    collection's wall time (s) and executor are recorded as ``elapsed_s`` and ``executor``:
    what a study reports its training phase cost.
    """
    from map_sim.rollout import RunConfig
    from map_sim.runs import EpisodeJob, PolicyRecipe, make_executor, run_jobs
    from map_sim.runs.sinks import CollectSamples
    from map_sim.scenarios import get_scenario, refuse_test_split

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    check_labeller(labeller)
    config = config or RunConfig()
    spec = get_scenario(scenario)
    splits = refuse_test_split(spec, list(range(seed, seed + episodes)), allow_test_split, "collect")
    grid = config.observation.grid
    recipe = PolicyRecipe.of(driver, driver_checkpoint)
    writer = ShardWriter(
        out_dir,
        {
            "scenario": spec.id,
            "policy": "expert",
            "driver": driver,
            "driver_checkpoint": str(driver_checkpoint) if driver_checkpoint is not None else None,
            "driver_checkpoint_sha256": recipe.checkpoint_sha256,
            "labels": "executed expert future" if driver == "expert" else f"{labeller} plan at the driver's states",
            "first_seed": seed,
            "episodes": episodes,
            "grid": {"size": grid.size, "resolution": grid.resolution},
            "channels": list(config.observation.channels),
            "v2x": config.observation.v2x.payload,  # not "none": each BEV is the cooperative input (v2x.fusion.fused_bev)
            "map_layers": list(MAP_LAYERS),
            "future": {"steps": PLAN_STEPS, "dt": PLAN_DT},
            "max_obstacles": MAX_OBSTACLES,
            "split": "validation if episode_seed % 10 == 9",
            "scenario_splits": splits,
            "allow_test_split": bool(allow_test_split),
            "failed": [],
        },
    )
    sink = CollectSamples(None if driver == "expert" else PolicyRecipe(labeller))
    jobs = [EpisodeJob(spec.id, s, recipe, config, (sink,)) for s in range(seed, seed + episodes)]
    owned = executor is None
    executor = executor or make_executor("local")
    writer.meta["executor"] = executor.description
    started = time.perf_counter()
    try:
        for outcome in run_jobs(jobs, executor, retries):
            if not outcome.ok:
                writer.meta["failed"].append({"seed": outcome.job.seed, "reason": outcome.failure})
                continue
            samples = outcome.products[0]
            writer.add(samples, outcome.job.seed)
            if on_episode:
                on_episode(outcome.job.seed, len(samples["command"]))
    finally:
        writer.meta["elapsed_s"] = round(time.perf_counter() - started, 1)
        writer.flush()
        if owned:
            executor.close()
    return writer.meta


def test_split_datasets(roots: list[Path]) -> list[str]:
    """``ROOT (N test episodes of SCENARIO)`` for each dataset in ``roots`` holding episodes of
    its scenario's test split (from its seeds, so datasets collected before splits existed
    are checked too)."""
    from map_sim.scenarios import get_scenario

    found = []
    for root in roots:
        meta = json.loads((Path(root) / "meta.json").read_text())
        spec = get_scenario(meta["scenario"])
        n = sum(1 for seed in meta["seeds"] if seed in spec.split("test"))
        if n:
            found.append(f"{root} ({n} test episodes of {spec.id})")
    return found


@dataclass
class SampleSet:
    """All shards of a collected directory, memory-mapped; ``index`` selects the samples."""

    root: Path
    arrays: dict[str, list[np.ndarray]]
    offsets: np.ndarray
    index: np.ndarray
    meta: dict

    @classmethod
    def open(cls, roots: Path | str | list, split: str | None = None) -> SampleSet:
        """Open one collected directory or several (concatenated, same grid and channels):
        split "train", "val" or None for all samples."""
        roots = [Path(r) for r in roots] if isinstance(roots, (list, tuple)) else [Path(roots)]
        arrays: dict[str, list[np.ndarray]] = {k: [] for k in FIELDS}
        meta = None
        for root in roots:
            meta_path = root / "meta.json"
            if not meta_path.exists():
                raise FileNotFoundError(f"{meta_path}: not a collected dataset (run map-sim collect)")
            try:
                this = json.loads(meta_path.read_text())
                shards = this["shards"]
            except (json.JSONDecodeError, KeyError) as exc:
                raise ValueError(f"{meta_path}: malformed ({exc})") from None
            if meta is not None and (this["grid"], this["channels"]) != (meta["grid"], meta["channels"]):
                raise ValueError(f"{meta_path}: grid or channels differ from {roots[0] / 'meta.json'}")
            meta = meta or this
            for shard in shards:
                for k in FIELDS:
                    path = root / shard["name"] / f"{k}.npy"
                    if not path.exists():
                        raise FileNotFoundError(f"{path}: missing field {k!r}")
                    arrays[k].append(np.load(path, mmap_mode="r"))
        sizes = [len(a) for a in arrays["command"]]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        seeds = np.concatenate([np.asarray(a) for a in arrays["episode_seed"]]) if sizes else np.zeros(0, np.int64)
        if split is None:
            index = np.arange(len(seeds))
        elif split in ("train", "val"):
            val = seeds % 10 == 9
            index = np.flatnonzero(val if split == "val" else ~val)
        else:
            raise ValueError(f"split must be 'train', 'val' or None, got {split!r}")
        return cls(roots[0], arrays, offsets, index, meta)

    def __len__(self) -> int:
        return len(self.index)

    def field(self, name: str) -> np.ndarray:
        """Field ``name`` (not a raster) of every sample of this split, in order."""
        return np.concatenate([np.asarray(a) for a in self.arrays[name]])[self.index]

    def batch(self, positions: np.ndarray) -> dict[str, np.ndarray]:
        """Samples at ``positions`` (into this split) with rasters unpacked to uint8 0/1."""
        rows = self.index[np.asarray(positions)]
        shard = np.searchsorted(self.offsets, rows, side="right") - 1
        # Which shard each row lives in and where, worked out once for every field.
        picks = [(s, np.flatnonzero(shard == s)) for s in np.unique(shard)]
        order = np.argsort(np.concatenate([where for _, where in picks]))
        out = {}
        for k in FIELDS:
            parts = [self.arrays[k][s][rows[where] - self.offsets[s]] for s, where in picks]
            out[k] = np.concatenate(parts)[order]
        width = int(self.meta["grid"]["size"])
        out["bev"] = np.unpackbits(out.pop("bev_bits"), axis=-1, count=width)
        out["masks"] = np.unpackbits(out.pop("mask_bits"), axis=-1, count=width)
        return out
