"""``map-sim compare``: two bench directories paired by seed, with answers computed by hand."""

import json

import pytest

from map_sim.compare import compare_runs, mcnemar_p
from map_sim.metrics.aggregate import METRICS
from tests.cli_runner import assert_one_line_error, invoke


def write_run(path, success, completion, *, seeds=None, scenario="intersection-v2", policy="map", bandwidth=None, maps=None):
    """A bench directory: run.json and one episode line per seed with the given success and
    route completion (every other metric at a fixed value)."""
    seeds = list(range(len(success))) if seeds is None else seeds
    path.mkdir(parents=True)
    config = {"sim_hz": 10, "observation": {"v2x": {"channel": {"bandwidth_bps": bandwidth}}}}
    (path / "run.json").write_text(json.dumps({"scenario": scenario, "policy": policy, "checkpoint_sha256": None,
                                               "config_hash": "h", "config": config}))
    lines = []
    for k, seed in enumerate(seeds):
        metrics = {name: (0.0 if m.kind == "rate" else 1.0) for name, m in METRICS.items()}
        metrics.update(success=float(success[k]), route_completion=completion[k])
        lines.append(json.dumps({"scenario": scenario, "policy": policy, "seed": seed, "map_id": (maps or {}).get(seed, f"m{seed}"),
                                 "termination": "route_end" if success[k] else "time_limit", "metrics": metrics}))
    (path / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return path


def test_exact_mcnemar_counts_only_the_discordant_episodes():
    assert mcnemar_p(0, 5) == pytest.approx(2 / 32)  # the most uneven split of 5: 2 · 0.5^5
    assert mcnemar_p(1, 3) == pytest.approx(10 / 16)  # P(X <= 1) + P(X >= 3) of Binomial(4, 0.5)
    assert mcnemar_p(0, 0) == 1.0  # no discordant episode: nothing against equal


def test_two_runs_are_paired_by_seed_with_hand_computed_answers(tmp_path):
    a = write_run(tmp_path / "a", [1, 1, 0, 0, 1, 0], [0.5] * 6)
    b = write_run(tmp_path / "b", [1, 0, 1, 1, 1, 1, 0], [0.6, 0.7, 0.5, 0.5, 0.6, 0.7, 0.9], policy="map-occ",
                  bandwidth=5000.0)
    c = compare_runs(a, b)
    assert (c.a, c.b, c.paired, c.only_in_a, c.only_in_b) == ("map", "map-occ", (0, 1, 2, 3, 4, 5), (), (6,))
    success = next(r for r in c.rates if r.name == "success")
    assert (success.a, success.b, success.only_a, success.only_b) == (3, 5, 1, 3)  # seed 1; seeds 2, 3, 5
    assert success.p == pytest.approx(10 / 16)
    completion = next(m for m in c.means if m.name == "route_completion")
    # differences 0.1, 0.2, 0, 0, 0.1, 0.2: mean 0.1, sd sqrt(0.04 / 5), t(0.975, 5) = 2.5706
    half = 2.570582 * (0.04 / 5) ** 0.5 / 6 ** 0.5
    assert (completion.mean_a, completion.mean_b, completion.diff) == pytest.approx((0.5, 0.6, 0.1))
    assert completion.ci95 == pytest.approx((0.1 - half, 0.1 + half), abs=1e-6)
    assert completion.p == pytest.approx(0.0409, abs=5e-4)  # t = 2.739 on 5 degrees of freedom
    same = next(m for m in c.means if m.name == "score")
    assert (same.diff, same.ci95, same.p) == (0.0, (0.0, 0.0), 1.0)  # every difference 0
    assert {r.name for r in c.rates} | {m.name for m in c.means} == {n for n, m in METRICS.items() if not m.timing}
    assert c.terminations == {"route_end": (3, 5), "time_limit": (3, 1)}
    assert c.config_diff == (("observation.v2x.channel.bandwidth_bps", None, 5000.0),)


def test_runs_of_other_episodes_are_refused_naming_the_field(tmp_path):
    a = write_run(tmp_path / "a", [1, 0], [1.0, 0.5])
    with pytest.raises(ValueError, match=r"b/run.json: field 'scenario' is 'roundabout-v2'.*not the same episodes"):
        compare_runs(a, write_run(tmp_path / "b", [1, 0], [1.0, 0.5], scenario="roundabout-v2"))
    with pytest.raises(ValueError, match=r"c/episodes.jsonl: seed 1's field 'map_id' is 'other'.*not the same episode"):
        compare_runs(a, write_run(tmp_path / "c", [1, 0], [1.0, 0.5], maps={1: "other"}))
    with pytest.raises(ValueError, match="share no episode seed"):
        compare_runs(a, write_run(tmp_path / "d", [1, 0], [1.0, 0.5], seeds=[7, 8]))


def test_the_command_prints_the_tables_writes_json_and_fails_in_one_line(tmp_path):
    a = write_run(tmp_path / "a", [0, 0, 0, 0, 0], [0.5] * 5)
    b = write_run(tmp_path / "b", [1, 1, 1, 1, 1], [1.0] * 5)
    result = invoke("compare", a, b, "--out", tmp_path / "cmp.json")
    assert result.exit_code == 0, result.stderr
    assert "5 paired episodes" in result.stdout and "0.0625" in result.stdout
    stored = json.loads((tmp_path / "cmp.json").read_text())
    assert next(r for r in stored["rates"] if r["name"] == "success")["only_b"] == 5
    assert_one_line_error(invoke("compare", a, tmp_path / "missing"), "missing/episodes.jsonl: not found")
    (tmp_path / "b" / "run.json").write_text("[]")  # JSON, but not a run description
    assert_one_line_error(invoke("compare", a, b), "b/run.json: not a run description")
    (tmp_path / "a" / "episodes.jsonl").write_text('{"seed": 1}\n{"seed": 2}\n')
    assert_one_line_error(invoke("compare", a, b), "a/episodes.jsonl:1: field 'scenario' missing")


def test_a_study_pairs_each_head_with_its_reference_seed_by_seed_and_tabulates_it(tmp_path):
    import dataclasses

    from map_sim.study.report import paired_table
    from map_sim.study.runner import paired_results, reference_of
    from map_sim.study.suites import QUICK

    suite = dataclasses.replace(QUICK, families=("intersection-v2",), heads=("map", "map-occ", "map-v2x-bev", "univ2x-head-v2x-bev", "map-paper"),
                                training_seeds=(0, 1))
    # univ2x-head-v2x-bev's twin univ2x-head is not in the suite, map-paper has its own recipe: no reference, no row
    assert [reference_of(suite, h) for h in suite.heads] == [None, "map", "map", None, None]
    base = tmp_path / "closed" / "intersection-v2"
    for seed in (0, 1):
        write_run(base / "map" / f"seed{seed}", [1, 1, 0, 0], [1.0] * 4, seeds=[10 + seed, 12 + seed, 14 + seed, 16 + seed])
        write_run(base / "map-occ" / f"seed{seed}", [1, 1, 1, seed], [1.0] * 4, seeds=[10 + seed, 12 + seed, 14 + seed, 16 + seed])
        write_run(base / "map-v2x-bev" / f"seed{seed}", [0, 0, 0, 0], [1.0] * 4, seeds=[10 + seed, 12 + seed, 14 + seed, 16 + seed])
    rows = paired_results(suite, tmp_path)["intersection-v2"]
    assert [(h, r, s) for h, r, s, _ in rows] == [("map-occ", "map", 0), ("map-occ", "map", 1), ("map-v2x-bev", "map", 0), ("map-v2x-bev", "map", 1)]
    success = [next(x for x in c.rates if x.name == "success") for *_, c in rows]
    assert [(x.a, x.b, x.only_a, x.only_b) for x in success] == [(2, 3, 0, 1), (2, 4, 0, 2), (2, 0, 2, 0), (2, 0, 2, 0)]
    table = paired_table("intersection-v2", rows)
    assert table[0] == "### intersection-v2: paired by episode (A the reference, B the head; exact McNemar test)"
    assert "| map-occ | map | 1 | 4 | 2 → 4 | 0 / 2 | 0.5 | 0 → 0 | 0 / 0 | 1 | 0 → 0 | 0 / 0 | 1 |" in table  # p = 2 · 0.5²
    assert paired_table("intersection-v2", []) == []


def test_a_side_split_across_directories_of_disjoint_episodes_is_pooled_as_one_run(tmp_path):
    # seeds 0, 2, 4 by one training seed of each side and 1, 3, 5 by the other
    a = [write_run(tmp_path / "a0", [1, 0, 1], [0.5] * 3, seeds=[0, 2, 4]), write_run(tmp_path / "a1", [0, 0, 1], [0.5] * 3, seeds=[1, 3, 5])]
    b = [write_run(tmp_path / "b0", [1, 1, 1], [0.5] * 3, seeds=[0, 2, 4], policy="map-occ"),
         write_run(tmp_path / "b1", [1, 1, 0], [0.5] * 3, seeds=[1, 3, 5], policy="map-occ")]
    c = compare_runs(a, b)
    assert (c.a, c.b, c.paired) == ("map", "map-occ", (0, 1, 2, 3, 4, 5))
    success = next(r for r in c.rates if r.name == "success")
    # a succeeds on 0, 4, 5; b on 0, 1, 2, 3, 4: only a on 5, only b on 1, 2, 3
    assert (success.a, success.b, success.only_a, success.only_b, success.p) == (3, 5, 1, 3, pytest.approx(10 / 16))
    with pytest.raises(ValueError, match=r"a2/episodes.jsonl: seed 4 is driven by another directory of the pool too"):
        compare_runs([*a, write_run(tmp_path / "a2", [1], [0.5], seeds=[4])], b)
    with pytest.raises(ValueError, match=r"a3/run.json: field 'scenario' is 'roundabout-v2'.*not one pool of episodes"):
        compare_runs([*a, write_run(tmp_path / "a3", [1], [0.5], seeds=[9], scenario="roundabout-v2")], b)
