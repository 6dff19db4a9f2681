"""The training recipe's chain (expert data, a model, the model driving, the expert labelling,
a fine-tune) reproduces its weights bit for bit when rerun, on a tiny chain."""

import numpy as np
from safetensors.numpy import load_file

from tests.cli_runner import invoke


def _chain(root):
    def ok(*args):
        r = invoke(*args)
        assert r.exit_code == 0, (args, r.stdout, r.stderr)

    ok("collect", "--scenario", "intersection-v2", "--episodes", "2", "--seed", "1008", "--workers", "1",
       "--out", root / "expert")  # seed 1008 trains, 1009 validates
    train = ("train", "--config", "small", "--seed", "0", "--threads", "1", "--batch-size", "16")
    ok(*train, "--data", root / "expert", "--epochs", "1", "--out", root / "round0.safetensors")
    ok("collect", "--scenario", "intersection-v2", "--episodes", "2", "--seed", "1018", "--driver", "map",
       "--driver-checkpoint", root / "round0.safetensors", "--workers", "2", "--out", root / "dagger-1")
    ok(*train, "--data", root / "expert", "--data", root / "dagger-1", "--epochs", "1", "--lr", "3e-4",
       "--init-from", root / "round0.safetensors", "--out", root / "round1.safetensors")
    return load_file(str(root / "round1.safetensors"))


def test_a_rerun_of_the_chain_gives_the_same_weights(tmp_path):
    first, second = _chain(tmp_path / "a"), _chain(tmp_path / "b")
    assert first.keys() == second.keys() and len(first) > 50
    for name in first:
        assert np.array_equal(first[name], second[name]), name
