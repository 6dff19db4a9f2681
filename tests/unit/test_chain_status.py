"""``map-sim chain-status``: a chain's standing read from a hand-built working directory whose
every answer is known (collections complete, partly written and missing; a finished round, one
with an epoch saved, one waiting)."""

import hashlib
import json

import numpy as np
from safetensors.numpy import save_file

from map_sim.study.chain_status import chain_status
from map_sim.study.recipe import COMPLETE, Collection, Recipe, Round, pin_workdir, round_checkpoint, round_finished
from tests.cli_runner import assert_one_line_error, invoke

THREE_ROUNDS = Recipe(
    "three-rounds",
    (
        Round((Collection("expert", 4, 1000),), 8, 1e-3),
        Round((Collection("dagger-1a", 3, 1010), Collection("dagger-1b", 3, 1013)), 2, 3e-4, 3, True),
        Round((Collection("dagger-2", 5, 1016),), 1, 3e-4, 3, True),
    ),
)


def write_checkpoint(path, history, train_samples):
    info = {"train_samples": train_samples, "history": history}
    save_file({"w": np.zeros(3, dtype=np.float32)}, str(path), metadata={"format": "map-sim/map-v1", "info": json.dumps(info)})


def build_chain(root):
    from dataclasses import asdict

    pin_workdir(root, {"recipe": asdict(THREE_ROUNDS), "scenario": "intersection-v2", "fusion": "adaptive",
                       "driver": "map", "seed": 1})
    (root / "data" / "expert").mkdir(parents=True)
    (root / "data" / "expert" / COMPLETE).touch()
    (root / "data" / "dagger-1a").mkdir()
    (root / "data" / "dagger-1a" / COMPLETE).touch()
    (root / "data" / "dagger-1b").mkdir()  # two of its three episodes flushed so far
    (root / "data" / "dagger-1b" / "meta.json").write_text(json.dumps({"seeds": [1013, 1014]}))
    write_checkpoint(round_checkpoint(root, 0), [{"l2_avg_m": 3.0, "elapsed_s": 60.0}, {"l2_avg_m": 2.5, "elapsed_s": 130.0}], 900)
    round_finished(root, 0).write_text(json.dumps({"train_s": 150.0}))  # resumes included: the marker's time wins
    write_checkpoint(round_checkpoint(root, 1), [{"l2_avg_m": 4.25, "elapsed_s": 42.0}], 1200)  # 1 of 2 epochs saved


def test_each_round_reports_its_collections_training_and_checkpoint_record(tmp_path):
    build_chain(tmp_path)
    pin, rounds = chain_status(tmp_path)
    assert pin["driver"] == "map" and pin["seed"] == 1
    assert [r.state for r in rounds] == ["finished", "training", "waiting"]
    first, second, third = rounds
    assert [(c.name, c.state, c.written) for c in first.collections] == [("expert", "complete", 4)]
    assert [(c.name, c.state, c.written) for c in second.collections] == [("dagger-1a", "complete", 3), ("dagger-1b", "partial", 2)]
    assert [(c.name, c.state, c.written) for c in third.collections] == [("dagger-2", "missing", 0)]
    assert (first.epochs_done, first.val_l2_m, first.train_min, first.train_samples) == (2, 2.5, 2.5, 900)
    assert (second.epochs_done, second.epochs, second.fine_tune, second.val_l2_m, second.train_min) == (1, 2, True, 4.25, 0.7)
    assert first.sha256 == hashlib.sha256(round_checkpoint(tmp_path, 0).read_bytes()).hexdigest()
    assert (third.epochs_done, third.val_l2_m, third.train_min, third.sha256) == (0, None, None, None)


def test_round_0_data_is_looked_for_where_the_study_shares_it(tmp_path):
    build_chain(tmp_path / "chain")
    import shutil

    shutil.move(tmp_path / "chain" / "data" / "expert", tmp_path / "expert-data" / "expert")
    assert chain_status(tmp_path / "chain")[1][0].collections[0].state == "missing"
    assert chain_status(tmp_path / "chain", tmp_path / "expert-data")[1][0].collections[0].state == "complete"


def test_the_command_prints_every_round_and_the_total(tmp_path, monkeypatch):
    import map_sim.cli

    monkeypatch.setattr(map_sim.cli.console, "width", 250)  # a row on one line, whatever the terminal
    build_chain(tmp_path)
    result = invoke("chain-status", tmp_path)
    assert result.exit_code == 0, result.stderr
    text = " ".join(result.stdout.split())
    assert "dagger-1b (partial, 2/3)" in text and "dagger-2 (missing)" in text
    assert "finished (8 epochs, from scratch)" in text and "epoch 1 saved (2 epochs, fine-tune)" in text
    assert "waiting (1 epoch, fine-tune)" in text
    assert "1 of 3 rounds finished; 3 min of training so far" in text


def test_a_directory_that_is_not_a_chain_is_one_line(tmp_path):
    assert_one_line_error(invoke("chain-status", tmp_path), str(tmp_path / "recipe.json"), "not a chain's working directory")
    (tmp_path / "recipe.json").write_text("[]")
    assert_one_line_error(invoke("chain-status", tmp_path), "recipe.json", "not a recipe pin")


def test_a_round_that_collects_nothing_names_the_window_it_trains_on(tmp_path, monkeypatch):
    from dataclasses import asdict

    import map_sim.cli

    consolidated = Recipe("consolidated", (*THREE_ROUNDS.rounds, Round((), 1, 3e-4, 3, True, ("expert", "dagger-2"))))
    pin_workdir(tmp_path, {"recipe": asdict(consolidated), "scenario": "intersection-v2", "fusion": "adaptive",
                           "driver": "map", "seed": 0})
    rounds = chain_status(tmp_path)[1]
    assert [r.train_on for r in rounds] == [(), (), (), ("expert", "dagger-2")]
    assert rounds[3].collections == ()
    monkeypatch.setattr(map_sim.cli.console, "width", 250)
    text = " ".join(invoke("chain-status", tmp_path).stdout.split())
    assert "none (trains on expert, dagger-2 only)" in text and "0 of 4 rounds finished" in text


def test_a_round_checkpoint_that_is_not_safetensors_is_one_line_naming_it(tmp_path):
    build_chain(tmp_path)
    round_checkpoint(tmp_path, 1).write_bytes(b"not a checkpoint")
    assert_one_line_error(invoke("chain-status", tmp_path), "round1.safetensors", "not a safetensors checkpoint")
