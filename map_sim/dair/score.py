"""Open-loop scoring of SPD replays: predictions from a file or from a registered policy."""

from __future__ import annotations

import dataclasses
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np

from map_sim.dair.format import SpdFormatError, load_json
from map_sim.dair.reader import SpdReplays
from map_sim.dair.replay import REPLAY_OBSERVATION
from map_sim.dair.targets import SampleInfo
from map_sim.observe.ego_status_noise import EgoStatusChannel, EgoStatusPerturbation
from map_sim.policy import WAYPOINT_LIMIT_M, make_policy
from map_sim.scenarios import get_scenario
from map_sim.types import PLAN_STEPS
from map_sim.v2x.link import V2XConfig


def _as_waypoints(value: object, path: Path, token: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SpdFormatError(path, token, "prediction is not numeric") from None
    if arr.size != PLAN_STEPS * 2:
        raise SpdFormatError(path, token, f"prediction shape {arr.shape}, expected (10, 2) or (1, 10, 2)")
    arr = arr.reshape(PLAN_STEPS, 2)
    if not np.isfinite(arr).all():
        raise SpdFormatError(path, token, "prediction contains NaN or inf")
    if np.abs(arr).max() > WAYPOINT_LIMIT_M:
        raise SpdFormatError(path, token, f"prediction beyond ±{WAYPOINT_LIMIT_M:g} m (5 s of driving cannot reach it)")
    return arr


def load_predictions(path: Path, allow_pickle: bool = False) -> dict[str, np.ndarray]:
    """token -> (10, 2) waypoints from JSON or NPZ, or a UniV2X-style pickle when allowed.

    Values may be bare arrays or objects with a ``planning_traj`` entry.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".json":
        data = load_json(path)
    elif suffix == ".npz":
        if not path.exists():
            raise SpdFormatError(path, "(file)", "missing")
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
            raise SpdFormatError(path, "(file)", f"not a numeric .npz archive ({exc})") from None
        except AttributeError:  # np.load returned a bare array (an .npy renamed .npz)
            raise SpdFormatError(path, "(file)", "an .npy array, not an .npz archive of token -> waypoints") from None
    elif suffix in (".pkl", ".pickle"):
        if not allow_pickle:
            raise SpdFormatError(path, "(file)", "reading a pickle executes code from it; pass --allow-pickle to trust it")
        try:
            with path.open("rb") as fh:
                data = pickle.load(fh)  # noqa: S301 - explicit opt-in above
        except (pickle.UnpicklingError, EOFError, OSError, AttributeError, ImportError, ValueError) as exc:
            raise SpdFormatError(path, "(file)", f"not a readable pickle ({type(exc).__name__}: {exc})") from None
    else:
        raise SpdFormatError(path, "(file)", f"unknown predictions format {suffix!r}; use .json, .npz or .pkl")
    if isinstance(data, list):  # UniV2X results: [{"token": ..., "planning_traj": ...}, ...]
        data = {str(row.get("token")): row for row in data if isinstance(row, dict)}
    if not isinstance(data, dict):
        raise SpdFormatError(path, "(root)", "expected a mapping token -> 10 × 2 waypoints")
    out = {}
    for token, value in data.items():
        if isinstance(value, dict):
            value = value.get("planning_traj")
        out[str(token)] = _as_waypoints(value, path, str(token))
    return out


def align_predictions(preds: dict[str, np.ndarray], infos: list[SampleInfo], path: Path) -> np.ndarray:
    """(N, 10, 2) in sample order; every sample needs a prediction."""
    missing = [i.token for i in infos if i.token not in preds]
    if missing:
        raise SpdFormatError(path, "(tokens)", f"{len(missing)} of {len(infos)} samples have no prediction (e.g. {missing[0]})")
    return np.stack([preds[i.token] for i in infos])


def policy_predictions(
    replays: SpdReplays, infos: list[SampleInfo], policy_name: str, on_sample=None, checkpoint=None,
    ego_status: EgoStatusPerturbation | None = None, v2x: V2XConfig | None = None,
) -> tuple[np.ndarray, dict]:
    """Run a registered policy (with ``checkpoint``'s weights if given) on every sample
    through the closed loop with the ego pinned to its log (``backends.replay.PinnedReplay``):
    ground-truth-perception observations with the sample's own 2 Hz ego status (corrupted by
    ``ego_status`` if given, sequence k's draws seeded by k) and, given ``v2x``, the messages
    of the roadside units the sequence's infrastructure side recorded, over that link (a
    sequence without units gets none); the plan the loop used is the prediction, the braking
    fallback where a plan was invalid (counted)."""
    from map_sim.backends.replay import PinnedReplay
    from map_sim.rollout import ClosedLoop, RunConfig, timed_act

    policy = make_policy(policy_name, checkpoint)
    observation = dataclasses.replace(REPLAY_OBSERVATION, v2x=v2x) if v2x is not None else REPLAY_OBSERVATION
    spec, config = get_scenario("spd-replay"), RunConfig(observation=observation)
    index = {i.token: k for k, i in enumerate(infos)}
    pred = np.zeros((len(infos), PLAN_STEPS, 2))
    invalid, latencies = 0, []
    for n, seq in enumerate(sorted(replays.samples)):
        loop = ClosedLoop(spec, config, PinnedReplay(replays, seq))
        loop.reset(0)
        policy.reset(0)
        status = EgoStatusChannel(ego_status or EgoStatusPerturbation(), n)
        samples = replays.samples[seq]
        for i, following in zip(samples, samples[1:] + [samples[-1]]):
            k = index[replays.frames[seq][i].frame_id]
            obs = dataclasses.replace(loop.observe(policy.needs_privileged), can_bus=status(infos[k].can_bus))
            plan, latency_ms = timed_act(policy, obs)
            loop.advance(plan, latency_ms, steps=following - i)  # on to the next sample's frame
            call = loop.last_plan_call
            invalid += call.invalid
            latencies.append(latency_ms)
            pred[k] = call.plan.waypoints
            if on_sample:
                on_sample()
        loop.close()
    return pred, {"plan_invalid": invalid, "plan_latency_ms_p50": float(np.median(latencies)) if latencies else 0.0}


def write_predictions(path: Path, infos: list[SampleInfo], pred: np.ndarray) -> None:
    """The JSON predictions format (token -> 10 × 2), e.g. to score a policy's output again."""
    Path(path).write_text(json.dumps({i.token: p.round(4).tolist() for i, p in zip(infos, pred)}))
