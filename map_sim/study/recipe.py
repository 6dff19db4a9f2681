"""Training recipes as data: DAgger chains of collection and training rounds, run resumably.

A recipe is a list of rounds. Round 0 collects expert episodes and trains a first model; each
later round lets the previous round's model drive (the expert labels every state it visits
with its own plan), then trains a fresh model or fine-tunes the previous one on everything
collected so far. ``run_recipe`` runs one for one head and training seed in a working
directory laid out as ``scripts/train_map_intersection.sh`` always did (``data/<name>/`` per
collection, ``round<k>.safetensors`` per round), so a chain started by the script resumes here.

Resuming: a collection marked ``COMPLETE`` is kept and an unfinished one collected again from
scratch (collection is deterministic); a finished training is marked
``round<k>.safetensors.COMPLETE`` (holding its training seconds, ``train_s``) and kept, an unfinished one resumes from its last finished
epoch. A finished round's checkpoint and marker are all a later run needs of it: given them,
the collections are collected again (the same data, from the same seeds and drivers) and the
training is not repeated, so a chain can be carried on where its data was lost. Every seed a recipe names must be in the scenario's train
split (collection refuses test episodes).

The trainer is reached through the ``map_sim.trainers`` entry point, so this module imports no
torch.
"""

from __future__ import annotations

import json
import shutil
from contextlib import nullcontext
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

from map_sim.policy import file_sha256
from map_sim.study.lock import held

COMPLETE = "COMPLETE"  # marker file of a finished collection
PIN = "recipe.json"  # what a working directory is being trained by


@dataclass(frozen=True)
class Collection:
    """``episodes`` train-split episodes from ``seed``, into ``data/<name>``."""

    name: str
    episodes: int
    seed: int


@dataclass(frozen=True)
class Round:
    """Collect (round 0: the expert drives; later: the previous round's model), then train on
    every collection so far for ``epochs`` at peak ``lr`` with lateral shifts of up to
    ``shift_px`` cells, from scratch or (``fine_tune``) from the previous round's weights.
    ``train_on``: the names of the collections so far to train on instead of all of them (a
    round that collects nothing and fine-tunes on a window of them consolidates)."""

    collections: tuple[Collection, ...]
    epochs: int
    lr: float
    shift_px: int = 0
    fine_tune: bool = False
    train_on: tuple[str, ...] = ()


@dataclass(frozen=True)
class Recipe:
    """Rounds trained with the model ``config`` (policies/map/config.py) and ``plan_head``, what
    its decoder predicts per step (``PLAN_HEADS``: "gaussian", UniV2X's μ, σ, ρ with σ and ρ
    unsupervised unless ``gaussian_nll`` > 0, the weight of their negative log-likelihood term;
    "mean", μ alone); ``labeller``, the privileged planner whose plans label the DAgger rounds'
    states ("expert", or "expert-commit", which keeps going once started)."""

    name: str
    rounds: tuple[Round, ...]
    config: str = "small"
    plan_head: str = "gaussian"
    labeller: str = "expert"
    gaussian_nll: float = 0.0

    def __post_init__(self) -> None:
        if not self.rounds or self.rounds[0].fine_tune or not self.rounds[0].collections:
            raise ValueError(f"recipe {self.name}: round 0 must collect and train from scratch")
        if self.plan_head == "mean" and self.gaussian_nll:
            raise ValueError(f"recipe {self.name}: plan head 'mean' has no σ and ρ for a Gaussian NLL term")
        for k, rnd in enumerate(self.rounds):
            known = {c.name for r in self.rounds[: k + 1] for c in r.collections}
            unknown = sorted(set(rnd.train_on) - known)
            if unknown:
                raise ValueError(f"recipe {self.name}: round {k} trains on {unknown}, not collected by then")

    @property
    def collections(self) -> tuple[Collection, ...]:
        return tuple(c for r in self.rounds for c in r.collections)

    def trains_as(self, other: Recipe) -> bool:
        """Whether ``other`` is this recipe for another model config: the same rounds, data,
        labels and objective (``paper-round0`` and ``nll-round0``), so that two heads trained
        by the two differ by their config alone."""
        return replace(self, name=other.name, config=other.config) == other


def window_note(train_on: tuple[str, ...]) -> str:
    """What a table cell adds after a round's collections for its ``Round.train_on`` window:
    " (trains on A, B only)", or nothing for a round that trains on everything so far."""
    return f" (trains on {', '.join(train_on)} only)" if train_on else ""


def _dagger_rounds(first_seed: int, episodes: int, rounds: range) -> tuple[Round, ...]:
    """Fine-tuning rounds: each drives ``episodes`` from the seed after the last, 2 epochs in
    its first round, 1 after, at lr 3e-4 with 3-cell shifts."""
    return tuple(
        Round((Collection(f"dagger-{r}", episodes, first_seed + episodes * k),), 2 if k == 0 else 1, 3e-4, 3, True)
        for k, r in enumerate(rounds)
    )


# The shipped `map` checkpoint's recipe (policies/map/checkpoints/MODEL_CARD.md, "Recipe"):
# 200 expert episodes and a first model (8 epochs); round 1 drives 120 episodes and trains a
# fresh model (4 epochs) that only drives round 2; round 2 a fresh model with shifts (8 epochs),
# the base of every fine-tune; rounds 3-8 fine-tune the previous one.
DAGGER_8 = Recipe(
    "dagger-8",
    (
        Round((Collection("expert", 200, 1000),), 8, 1e-3),
        Round((Collection("dagger-1a", 60, 1400), Collection("dagger-1b", 60, 1460)), 4, 1e-3),
        Round((Collection("dagger-2", 120, 1520),), 8, 1e-3, 3),
        *_dagger_rounds(1640, 120, range(3, 9)),
    ),
)

# The study's recipe: map's, with the decoder's σ and ρ removed (issue 17 asks for them
# supervised or removed; at round 0 the NLL term moved nothing beyond the training-seed spread
# on dev, README "Measured at round 0"), so every head of the study predicts μ alone.
DAGGER_8_MEAN = Recipe("dagger-8-mean", DAGGER_8.rounds, plan_head="mean")

# Small enough for CI and `map-sim study --quick`: an expert round and one fine-tuning round
# (seed 1009 is the validation episode: seed % 10 == 9, map_sim/dataset.py), with the study
# recipe's plan head and NLL term.
STUDY_NLL = 0.1  # the study's Gaussian NLL weight (dagger-8-nll-consolidated; measured at round 0, not tuned)
TINY = Recipe(
    "tiny",
    (
        Round((Collection("expert", 6, 1004),), 1, 1e-3),
        Round((Collection("dagger-1", 3, 1010),), 1, 3e-4, 3, True),
    ),
    gaussian_nll=STUDY_NLL,
)

# Round 0 of the study's recipe (dagger-8-nll-consolidated): the expert's 200 episodes, 8
# epochs, σ and ρ supervised; the small config's peer of the `paper` config below.
NLL_ROUND0 = Recipe("nll-round0", (DAGGER_8.rounds[0],), gaussian_nll=STUDY_NLL)

# The `paper` config (UniV2X's planner size, ~6 M parameters, ~40x the small config's training
# cost a sample here) by round 0 of the study's recipe. Its peer is `map` by nll-round0, the
# small config by the same round (the `paper` suite). No DAgger rounds: each one would add
# hours of CPU.
PAPER_ROUND0 = replace(NLL_ROUND0, name="paper-round0", config="paper")

# map's recipe with DAgger labels that commit (README, "Where the shipped map loses its routes"):
# at a learner's stalls the expert's fresh labels flip between go and stay, the committed ones
# half as often; round 0's expert data is the same.
DAGGER_8_COMMIT = Recipe("dagger-8-commit", DAGGER_8.rounds, labeller="expert-commit")

# map's recipe and a ninth round that collects nothing: one more epoch of round 8's fine-tune
# on the expert's episodes and the last four DAgger collections only. Chosen on dev (README,
# "Where the shipped map loses its routes": 0.62-0.63 success on dev 150 for two fine-tune
# seeds, against round 8's 0.55).
DAGGER_8_CONSOLIDATED = Recipe(
    "dagger-8-consolidated",
    (*DAGGER_8.rounds, Round((), 1, 3e-4, 3, True, ("expert", "dagger-5", "dagger-6", "dagger-7", "dagger-8"))),
)

# The study's recipe in the twenty-seventh session: the shipped heads' (dagger-8-consolidated)
# with σ and ρ removed. It extends dagger-8-mean by round 9, so a study chain begun by that one
# is carried on (``extends``), its rounds 0-8 kept.
DAGGER_8_MEAN_CONSOLIDATED = Recipe("dagger-8-mean-consolidated", DAGGER_8_CONSOLIDATED.rounds, plan_head="mean")

# The study's recipe since the twenty-eighth session: the shipped heads' recipe with σ and ρ
# supervised by the Gaussian NLL at the weight measured at round 0 (README, "Measured at round
# 0"; not tuned). Chosen on dev over dagger-8-mean-consolidated (σ and ρ removed) by a rule fixed
# before its numbers (README, "The third way, σ and ρ supervised"): map seed 0's round 9
# succeeded in 103 of 150 dev episodes against the mean head's 61 (exact McNemar p 1.6e-8).
DAGGER_8_NLL_CONSOLIDATED = Recipe("dagger-8-nll-consolidated", DAGGER_8_CONSOLIDATED.rounds, gaussian_nll=STUDY_NLL)

RECIPES = {r.name: r for r in (DAGGER_8_CONSOLIDATED, DAGGER_8, DAGGER_8_MEAN, DAGGER_8_MEAN_CONSOLIDATED, DAGGER_8_NLL_CONSOLIDATED,
                               DAGGER_8_COMMIT, TINY, NLL_ROUND0, PAPER_ROUND0)}


@dataclass(frozen=True)
class RecipeEvent:
    """Progress of a recipe run: ``kind`` is "kept" (a finished collection or training left
    as it was), "collect" or "train", before the step runs."""

    kind: str
    round: int
    what: str

    def __str__(self) -> str:
        return f"round {self.round}: {self.kind} {self.what}"


def round_checkpoint(workdir: Path, k: int) -> Path:
    return Path(workdir) / f"round{k}.safetensors"


def round_finished(workdir: Path, k: int) -> Path:
    """Round ``k``'s marker: its checkpoint is final (it holds the training seconds)."""
    out = round_checkpoint(workdir, k)
    return out.with_name(out.name + "." + COMPLETE)


def recorded(path: Path, key: str) -> object:
    """``key`` of the JSON object in the file at ``path`` (a round's marker, a collection's
    ``meta.json``); None where the file, the object or the key is missing (a marker written
    before it kept that field)."""
    try:
        return json.loads(Path(path).read_text()).get(key)
    except (OSError, json.JSONDecodeError, AttributeError):
        return None


def recorded_seconds(path: Path, key: str) -> float | None:
    """``recorded(path, key)`` where it is a number of seconds (a marker's ``train_s``, a
    collection's ``elapsed_s``), else None."""
    value = recorded(path, key)
    return float(value) if isinstance(value, (int, float)) else None


def round_kept(workdir: Path, k: int) -> bool:
    """Whether round ``k`` is finished: its checkpoint and its marker are there, and the
    checkpoint is the file the marker recorded (a marker from before the hash was kept is
    trusted). ValueError where the checkpoint was replaced after its round finished: a chain
    resumed on it would carry another chain's round."""
    out, done = round_checkpoint(workdir, k), round_finished(workdir, k)
    if not (out.exists() and done.exists()):
        return False
    sha = recorded(done, "sha256")
    if sha is not None and sha != file_sha256(out):
        raise ValueError(f"{out}: not the checkpoint its round finished with (its marker {done.name} records sha256 "
                         f"{str(sha)[:8]}…, the file is {file_sha256(out)[:8]}…); put that round's file back, or remove "
                         f"both to train the round again")
    return True


def collection_dir(workdir: Path, k: int, name: str, shared_data: Path | None = None) -> Path:
    """Where round ``k``'s collection ``name`` lives: ``shared_data`` for round 0's when given
    (a study collects the expert's episodes once for every head), else ``workdir/data``."""
    return (Path(shared_data) if k == 0 and shared_data is not None else Path(workdir) / "data") / name


def extends(run: dict, pinned: dict) -> bool:
    """Whether ``run`` carries on the run ``pinned``: the same run but for a recipe (of any
    name) whose rounds begin with all of the pinned recipe's and add more, so every round
    trained there is one of its own (a chain of ``dagger-8`` taken on by ``dagger-8-consolidated``)."""
    def rest(d: dict, *keys: str) -> dict:
        return {k: v for k, v in d.items() if k not in keys}

    new, old = run.get("recipe"), pinned.get("recipe")
    if not (isinstance(new, dict) and isinstance(old, dict) and rest(run, "recipe") == rest(pinned, "recipe")):
        return False
    rounds, done = new.get("rounds", []), old.get("rounds", [])
    return rest(new, "name", "rounds") == rest(old, "name", "rounds") and len(rounds) > len(done) and rounds[:len(done)] == done


def pin_workdir(workdir: Path, run: dict) -> None:
    """Record in ``workdir`` what trains there (``run``: recipe, scenario, head, seed, ...), or
    refuse a directory another run made: resuming it would mix two runs' rounds. A run that
    ``extends`` the pinned one takes the directory on (its pin replaces the old)."""
    path = Path(workdir) / PIN
    run = json.loads(json.dumps(run))  # tuples as the JSON lists they come back as
    if path.exists():
        found = json.loads(path.read_text())
        if found == run:
            return
        if not extends(run, found):
            changed = sorted(k for k in run.keys() | found.keys() if run.get(k) != found.get(k))
            raise ValueError(f"{path}: this directory was trained with other {', '.join(changed)}; "
                             f"use another directory, or remove {workdir} to train it again")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(run, indent=2))


def ensure_collection(out: Path, k: int, c: Collection, emit: Callable[[RecipeEvent], None], shared: bool,
                      collect_into: Callable[[], dict]) -> None:
    """Collection ``c`` of round ``k`` finished in ``out``: kept where it is, else collected
    again from scratch by ``collect_into`` (collection is deterministic). A ``shared`` one (a
    study's expert data, under ``shared_data``) may be under way in another process: it is
    waited for, then what that process made is kept."""
    with held(out.parent, wait=True) if shared else nullcontext():
        if (out / COMPLETE).exists():
            emit(RecipeEvent("kept", k, str(out)))
            return
        if out.exists():
            shutil.rmtree(out)  # unfinished: start it again
        emit(RecipeEvent("collect", k, f"{c.episodes} episodes from seed {c.seed} into {out}"))
        meta = collect_into()
        if meta["failed"]:
            raise RuntimeError(f"{out}: {len(meta['failed'])} episode(s) failed, e.g. seed {meta['failed'][0]['seed']}: "
                               f"{meta['failed'][0]['reason']}; rerun to collect it again")
        (out / COMPLETE).touch()


def run_recipe(
    recipe: Recipe,
    workdir: Path,
    scenario: str,
    fusion: str,
    driver: str,
    *,
    seed: int = 0,
    executor=None,
    retries: int = 1,
    bev_signals: bool = False,
    threads: int = 2,
    device: str = "cpu",
    shared_data: Path | None = None,
    trainer: str = "map",
    v2x: str = "none",
    on_event: Callable[[RecipeEvent], None] | None = None,
    on_episode: Callable[[int, int], None] | None = None,
    on_epoch: Callable[[int, dict], None] | None = None,
) -> Path:
    """Run ``recipe`` for the head ``fusion`` (driven in DAgger rounds as policy ``driver``)
    with training seed ``seed`` in ``workdir``; returns the last round's checkpoint.

    ``shared_data``: where round 0's expert collections live instead of ``workdir/data`` (the
    expert's episodes are the same for every head and training seed, so a study collects them
    once). ``v2x``: the payload a cooperative head gets over an ideal link (no latency, no
    loss) while its rounds are collected, and fuses into its input (``map_sim.v2x``); round 0's
    expert data is then collected with it too, so it is not shared. The directory is pinned
    to this run (``recipe.json``, ``pin_workdir``).
    ``executor`` runs the collections (default: in this process), each episode rerun up
    to ``retries`` times if it raises or loses its worker."""
    from map_sim.dataset import collect
    from map_sim.observe.builder import ObservationConfig
    from map_sim.registry import load_entry_point
    from map_sim.rollout import RunConfig
    from map_sim.v2x.link import V2XConfig

    train = load_entry_point("map_sim.trainers", trainer)
    config = RunConfig(observation=ObservationConfig(signals=bev_signals, v2x=V2XConfig(v2x)))
    workdir = Path(workdir)
    cooperative = {"v2x": v2x} if v2x != "none" else {}  # absent otherwise: older pins stay valid
    pinned = asdict(recipe)
    for field, default in (("plan_head", "gaussian"), ("labeller", "expert"), ("gaussian_nll", 0.0)):
        if pinned[field] == default:
            del pinned[field]  # absent: pins written before the field stay valid
    for rnd in pinned["rounds"]:
        if not rnd["train_on"]:
            del rnd["train_on"]  # likewise
    with held(workdir):  # one process per chain: a second is refused (WorkdirBusy)
        pin_workdir(workdir, {"recipe": pinned, "scenario": scenario, "fusion": fusion, "driver": driver,
                              "seed": seed, "bev_signals": bev_signals, "trainer": trainer, **cooperative})
        emit = on_event or (lambda event: None)
        last_round = len(recipe.rounds) - 1
        final = round_checkpoint(workdir, last_round)
        if round_kept(workdir, last_round):
            # A finished chain is kept whole even where its data is gone (only checkpoints and
            # markers survive a lost machine): nothing is left to train, so nothing is collected.
            emit(RecipeEvent("kept", last_round, str(final)))
            return final
        if cooperative:
            shared_data = None  # the expert's data carries the fused BEV: its own
        data: list[Path] = []
        for k, rnd in enumerate(recipe.rounds):
            previous = round_checkpoint(workdir, k - 1) if k else None
            for c in rnd.collections:
                out = collection_dir(workdir, k, c.name, shared_data)
                data.append(out)
                ensure_collection(
                    out, k, c, emit, shared=out.parent != workdir / "data",
                    collect_into=lambda: collect(  # called at once, in this iteration
                        scenario, c.episodes, c.seed, out, executor, config, on_episode,
                        driver="expert" if k == 0 else driver, driver_checkpoint=previous, retries=retries,
                        labeller=recipe.labeller if k else "expert",  # round 0's expert drives: nothing to label
                    ),
                )
            out = round_checkpoint(workdir, k)
            if round_kept(workdir, k):
                emit(RecipeEvent("kept", k, str(out)))
                continue
            chosen = [d for d in data if d.name in rnd.train_on] if rnd.train_on else list(data)
            emit(RecipeEvent("train", k, f"{rnd.epochs} epoch(s) on {len(chosen)} collection(s) into {out}"))
            last = train(
                chosen, recipe.config, out, fusion=fusion, resume=True, on_epoch=on_epoch,
                init_from=previous if rnd.fine_tune else None, epochs=rnd.epochs, lr=rnd.lr, seed=seed,
                threads=threads, device=device, shift_px=rnd.shift_px, plan_head=recipe.plan_head,
                gaussian_nll=recipe.gaussian_nll,
            )
            # the round's training time (resumes included) and the file it finished with
            round_finished(workdir, k).write_text(json.dumps({"train_s": last.get("elapsed_s"), "sha256": file_sha256(out)}))
        return final
