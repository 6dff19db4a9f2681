"""The study's report: STUDY.md and its figures, written from the results on disk.

Closed loop per family: every row (baseline, or head and training seed) with its per-episode
95 % intervals, then each head's mean and spread across training seeds. Open loop per family:
UniV2X-parity L2 / collision / off-road (mean of the 2.5, 3.5 and 4.5 s horizons) and the
challenge score; MAP's fusion weight α by route command and speed band, from the planner
traces of the closed loop. Then, per family, whether ranking the heads by open-loop L2 orders them as
closed-loop success and collisions do, and a figure of open-loop L2 against closed-loop
collision rate per head.
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from map_sim.planner_trace import SPEED_BANDS
from map_sim.study.recipe import window_note
from map_sim.study.suites import POOLED, Suite, replayed_family, twin_of

if TYPE_CHECKING:
    from map_sim.compare import RunComparison

CLOSED = (("success_rate", "success"), ("collision_rate", "collision"), ("at_fault_collision_rate", "at fault"),
          ("offroad_rate", "off-road"), ("route_completion", "completion"))
OPEN = (("l2", "L2 m"), ("collision_rate", "collision %"), ("offroad_rate", "off-road %"))


def _ci(metric: dict) -> str:
    lo, hi = metric["ci95"]
    return f"{metric['mean']:.2f} [{lo:.2f}, {hi:.2f}]"


def _spread(values: list[float]) -> str:
    """Mean ± sample standard deviation across training seeds (± 0 for one seed)."""
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.mean(values):.3g} ± {sd:.2g}"


def _head_of(label: str) -> str | None:
    return label.split("/")[0] if "/" in label else None


def closed_tables(family: str, rows: dict[str, dict]) -> list[str]:
    whole = max(rows.values(), key=lambda s: s["episodes"])
    shared = any("share" in s for s in rows.values())
    lines = [f"### {family}: closed loop, {whole['split']} split, {whole['episodes']} episodes from seed {whole['seed']}", ""]
    if shared:
        lines += ["Each head's training seeds share these episodes (seed k of n drives every n-th, from the k-th), so "
                  "a seed's row holds its share and the `(seeds pooled)` row all of them, each driven once; the "
                  "baselines drive them all.", ""]
    lines += ["| policy | episodes | " + " | ".join(name for _, name in CLOSED) + " | time-outs |",
              "|---|---|" + "---|" * (len(CLOSED) + 1)]
    for label, s in rows.items():
        cells = [_ci(s["metrics"][key]) for key, _ in CLOSED]
        lines.append(f"| {label} | {s['completed']} | " + " | ".join(cells) + f" | {s['terminations'].get('time_limit', 0)} |")
    heads = _by_head(rows)
    if heads:
        noise = " | success sd from episodes alone" if shared else ""
        lines += ["", f"Across training seeds (mean ± sd of the seeds' means, {family}):", "",
                  "| head | seeds | " + " | ".join(name for _, name in CLOSED) + noise + " |",
                  "|---|---|" + "---|" * (len(CLOSED) + bool(shared))]
        for head, members in heads.items():
            cells = [_spread([m["metrics"][key]["mean"] for m in members]) for key, _ in CLOSED]
            if shared:
                cells.append(f"{episode_noise_sd(members):.2g}")
            lines.append(f"| {head} | {len(members)} | " + " | ".join(cells) + " |")
        if shared:
            lines += ["", "Where the seeds drove different episodes, their means differ by episode-to-episode chance "
                      "as well as by training seed: the last column is the sd the seeds' success rates would show "
                      "from the episodes alone (√(p(1 − p)/n) at the pooled rate p and a seed's n episodes); a "
                      "spread not above it says nothing about the training seed."]
    return lines + [""]


def episode_noise_sd(members: list[dict]) -> float:
    """The sd of a success rate over one seed's share of the episodes from sampling alone,
    √(p(1 − p)/n), at the seeds' pooled rate p and their mean share n."""
    n = [m["metrics"]["success_rate"]["n"] for m in members]
    p = sum(m["metrics"]["success_rate"]["mean"] * k for m, k in zip(members, n)) / sum(n)
    return (p * (1 - p) / statistics.mean(n)) ** 0.5


def open_tables(family: str, rows: dict[str, dict]) -> list[str]:
    some = next(iter(rows.values()))
    lines = [f"### {family}: open loop on the expert's test episodes ({len(some['sequences'])} sequences, "
             f"{some['frames']} samples; mean of 2.5 / 3.5 / 4.5 s)", "",
             "| policy | " + " | ".join(name for _, name in OPEN) + " | score |", "|---|" + "---|" * (len(OPEN) + 1)]
    for label, r in rows.items():
        lines.append(f"| {label} | " + " | ".join(f"{r[key]['avg']:.3g}" for key, _ in OPEN) + f" | {r['score']:.3g} |")
    heads = _by_head(rows)
    if heads:
        lines += ["", "| head | seeds | " + " | ".join(name for _, name in OPEN) + " | score |",
                  "|---|---|" + "---|" * (len(OPEN) + 1)]
        for head, members in heads.items():
            cells = [_spread([m[key]["avg"] for m in members]) for key, _ in OPEN]
            lines.append(f"| {head} | {len(members)} | " + " | ".join(cells) + f" | {_spread([m['score'] for m in members])} |")
    return lines + [""]


def _by_head(rows: dict[str, dict]) -> dict[str, list[dict]]:
    heads: dict[str, list[dict]] = {}
    for label, r in rows.items():
        if _head_of(label):
            heads.setdefault(_head_of(label), []).append(r)
    return heads


def head_means(closed: dict[str, dict], opened: dict[str, dict]) -> dict[str, dict[str, float]]:
    """Per head, the seeds' mean of open-loop L2 and of closed-loop success and collision rates."""
    out = {}
    for head, members in _by_head(closed).items():
        opens = _by_head(opened).get(head, [])
        out[head] = {
            "l2": statistics.mean(m["l2"]["avg"] for m in opens) if opens else float("nan"),
            "success": statistics.mean(m["metrics"]["success_rate"]["mean"] for m in members),
            "collision": statistics.mean(m["metrics"]["collision_rate"]["mean"] for m in members),
        }
    return out


def _ranked(means: dict[str, dict[str, float]], key: str, sign: float) -> list[list[str]]:
    """Heads best first by ``sign * means[head][key]`` (lower is better), tied heads grouped."""
    groups: list[list[str]] = []
    for head in sorted(means, key=lambda h: (sign * means[h][key], h)):
        if groups and means[groups[-1][0]][key] == means[head][key]:
            groups[-1].append(head)
        else:
            groups.append([head])
    return groups


def _order(groups: list[list[str]], word: str) -> str:
    return f" {word} ".join(" = ".join(g) for g in groups)


def ranking_lines(family: str, means: dict[str, dict[str, float]]) -> list[str]:
    """Whether ranking heads by open-loop L2 (lower first) orders them as closed-loop success
    (higher first) and collision rate (lower first) do; heads tied on a metric must be tied
    on L2 too for the rankings to agree."""
    if len(means) < 2:
        return []
    by_l2, by_success, by_collision = _ranked(means, "l2", 1), _ranked(means, "success", -1), _ranked(means, "collision", 1)
    words = {True: "agrees with", False: "**disagrees with**"}
    return [f"- {family}: by open-loop L2, {_order(by_l2, '<')}; by closed-loop success, {_order(by_success, '>')}; "
            f"by collision rate, {_order(by_collision, '<')}. The open-loop ranking {words[by_l2 == by_success]} the "
            f"success ranking and {words[by_l2 == by_collision]} the collision ranking (seed means; see the spreads "
            f"above before reading an order into differences within them)."]


def l2_collision_figure(path: Path, family: str, closed: dict[str, dict], opened: dict[str, dict]) -> Path:
    """Open-loop L2 (x) against closed-loop collision rate (y), one point per head and seed
    with the collision rate's 95 % interval."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for head in _by_head(closed):
        xs, ys, lo, hi = [], [], [], []
        for label, s in closed.items():
            if _head_of(label) == head and label in opened:
                m = s["metrics"]["collision_rate"]
                xs.append(opened[label]["l2"]["avg"])
                ys.append(m["mean"])
                lo.append(m["mean"] - m["ci95"][0])
                hi.append(m["ci95"][1] - m["mean"])
        ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", capsize=3, label=head)
    ax.set_xlabel("open-loop L2 (m, mean of 2.5 / 3.5 / 4.5 s)")
    ax.set_ylabel("closed-loop collision rate (episodes)")
    ax.set_title(f"{family}: one point per training seed, 95 % interval")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _alpha_rows(rows: dict[str, dict]) -> dict[str, dict]:
    """``{row label: planner_info["alpha"]}`` of the rows whose planner reported α."""
    return {label: s["planner_info"]["alpha"] for label, s in rows.items() if s.get("planner_info", {}).get("alpha")}


def _pyplot():
    """matplotlib's pyplot on the file-only Agg backend (no display here or in CI)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def alpha_table(family: str, rows: dict[str, dict]) -> list[str]:
    """MAP's fusion weight α (1: all ego-status query, 0: all map query) by route command and
    speed band, per row that reported one: mean ± sd over planner calls (calls)."""
    traced = _alpha_rows(rows)
    if not traced:
        return []
    bands = ["all", *(band for band, *_ in SPEED_BANDS)]
    lines = [f"### {family}: MAP's α by command and speed (closed loop; 1 = ego-status query only, 0 = map query only)",
             "", "| policy | command | " + " | ".join(bands) + " |", "|---|---|" + "---|" * len(bands)]
    for label, commands in traced.items():
        for command, groups in commands.items():
            cells = [f"{g['mean']:.2f} ± {g['sd']:.2f} ({g['calls']})" if (g := groups.get(b)) else "–" for b in bands]
            lines.append(f"| {label} | {command} | " + " | ".join(cells) + " |")
    return lines + [""]


def alpha_figure(path: Path, family: str, rows: dict[str, dict]) -> Path | None:
    """α's mean (± sd over calls) by command and speed band, one series per traced row."""
    traced = _alpha_rows(rows)
    if not traced:
        return None
    plt = _pyplot()
    groups = sorted({(c, b) for commands in traced.values() for c, bands in commands.items() for b in bands if b != "all"},
                    key=lambda cb: (cb[0], [b for b, *_ in SPEED_BANDS].index(cb[1])))
    fig, ax = plt.subplots(figsize=(max(6, len(groups)), 4.5))
    width = 0.8 / len(traced)
    for k, (label, commands) in enumerate(traced.items()):
        xs = [i + (k - (len(traced) - 1) / 2) * width for i, (c, b) in enumerate(groups) if b in commands.get(c, {})]
        stats = [commands[c][b] for c, b in groups if b in commands.get(c, {})]
        ax.errorbar(xs, [g["mean"] for g in stats], yerr=[g["sd"] for g in stats], fmt="o", capsize=3, label=label)
    ax.set_xticks(range(len(groups)), [f"{c}\n{b}" for c, b in groups])
    ax.set_ylim(0, 1)
    ax.set_ylabel("α (1: ego-status query, 0: map query)")
    ax.set_title(f"{family}: MAP's fusion weight by command and speed (± sd over calls)")
    ax.legend(fontsize="small")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _pooled_alpha(band: str):
    """A summary's α mean over its traced planner calls in speed ``band`` ("all", or a
    ``SPEED_BANDS`` name), all commands pooled; None if none. α rises with speed, so a sweep
    level that changes how long the ego spends at each speed moves the "all" mean without
    the planner's weighting changing: the bands show what moves within a speed."""
    def pooled(summary: dict) -> float | None:
        groups = [g[band] for g in summary.get("planner_info", {}).get("alpha", {}).values() if band in g]
        calls = sum(g["calls"] for g in groups)
        return sum(g["mean"] * g["calls"] for g in groups) / calls if calls else None

    return pooled


def _mean_of(metric: str):
    """A summary's mean of ``metric``, None where the summary has none (no episode finished)."""
    return lambda s: s["metrics"][metric]["mean"] if metric in s["metrics"] else None


SWEEP_METRICS = (
    ("success", "closed", _mean_of("success_rate")),
    ("collision", "closed", _mean_of("collision_rate")),
    ("route completion", "closed", _mean_of("route_completion")),
    ("score", "closed", _mean_of("score")),
    ("received B/s", "closed", lambda s: s["v2x"]["received_bytes_per_s"] if "v2x" in s else None),
    ("α (all calls)", "closed", _pooled_alpha("all")),
    *((f"α ({band}, {lo:g}{f'–{hi:g}' if hi != math.inf else '+'} m/s)", "closed", _pooled_alpha(band))
      for band, lo, hi in SPEED_BANDS if band != "stopped"),
    ("open-loop L2 m", "open", lambda r: r["l2"]["avg"]),
)


def sweep_values(cells: dict[str, dict]) -> dict[str, dict[str, list[list[float]]]]:
    """``{metric: {policy or head: [values of each level: one per row (seed)]}}`` of one
    sweep's ``{level: {"closed": ..., "open": ...}}``; metrics a row does not report are left out."""
    out: dict[str, dict[str, list[list[float]]]] = {}
    levels = list(cells)
    for name, side, value in SWEEP_METRICS:
        for k, level in enumerate(levels):
            for label, result in cells[level][side].items():
                v = value(result)
                if v is None:
                    continue
                series = out.setdefault(name, {}).setdefault(_head_of(label) or label, [[] for _ in levels])
                series[k].append(v)
    return out


def sweep_table(sweep, cells: dict[str, dict], family: str, episodes: int) -> list[str]:
    """One sweep: each policy's metrics at every level (heads: mean ± sd across seeds)."""
    values = sweep_values(cells)
    fixed = "".join(f" with `--set {f}`" for f in sweep.fixed)
    lines = [f"### {sweep.name} (`--set {sweep.key}=LEVEL`{fixed}): {episodes} test episodes of {family} per row and level"
             + ("; open loop on the exported replays" if sweep.open_loop else
                "; the cooperative heads, each over its own payload" if sweep.v2x else
                "; closed loop only (open loop sees ground-truth perception)"),
             "", "| policy | metric | " + " | ".join(cells) + " |", "|---|---|" + "---|" * len(cells)]
    for name, series in values.items():
        for policy, per_level in series.items():
            lines.append(f"| {policy} | {name} | " + " | ".join(_spread(v) if v else "–" for v in per_level) + " |")
    return lines + [""]


def sweep_figure(path: Path, sweep, cells: dict[str, dict]) -> Path:
    """Degradation curves: each metric against the sweep's level, one line per policy or head
    (mean, with the sd across training seeds as error bars)."""
    plt = _pyplot()
    values = sweep_values(cells)
    levels = list(cells)
    # One colour per policy in every panel (α is drawn for MAP heads only).
    colours = {policy: f"C{k}" for k, policy in enumerate(dict.fromkeys(p for series in values.values() for p in series))}
    fig, axes = plt.subplots(1, len(values), figsize=(4 * len(values), 3.6), squeeze=False)
    for ax, (name, series) in zip(axes[0], values.items()):
        for policy, per_level in series.items():
            xs = [k for k, v in enumerate(per_level) if v]
            means = [statistics.mean(per_level[k]) for k in xs]
            sds = [statistics.stdev(per_level[k]) if len(per_level[k]) > 1 else 0.0 for k in xs]
            ax.errorbar(xs, means, yerr=sds, marker="o", capsize=3, label=policy, color=colours[policy])
        ax.set_xticks(range(len(levels)), levels)
        ax.set_xlabel(sweep.key.rsplit(".", 1)[-1])
        ax.set_title(name)
    axes[0][0].legend(fontsize="small")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# The paper's transmission costs (its Table 1, bytes per second): BEV feature fusion, UniV2X's
# query fusion, MAP with occupancy omitted.
PAPER_BPS = (("BEV fusion 8.19e7", 8.19e7), ("UniV2X 8.09e5", 8.09e5), ("MAP 1.69e5", 1.69e5))
V2X_METRICS = ("collision", "route completion", "score")


def v2x_figure(path: Path, suite: Suite, sensitivity: dict[str, dict], closed: dict[str, dict]) -> Path:
    """Every V2X sweep's levels as points: each cooperative head's collision rate, route
    completion and score against the bytes per second it received (mean over seeds), beside
    the paper's three transmission costs, with each no-fusion twin's closed-loop value as a
    dashed line (a twin reads no link, so it costs 0 B/s)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(V2X_METRICS), figsize=(4.5 * len(V2X_METRICS), 3.8), squeeze=False)
    sweeps = [sweep for sweep in suite.sweeps if sweep.v2x and sweep.name in sensitivity]
    heads = suite.cooperative_heads
    twins = list(dict.fromkeys(twin_of(h) for h in heads))  # one dashed line per twin, however many heads share it
    twin_rows = {t: [r for label, r in closed.items() if _head_of(label) == t] for t in twins}
    value = {name: fn for name, _, fn in SWEEP_METRICS}
    for ax, metric in zip(axes[0], V2X_METRICS):
        for k, head in enumerate(heads):
            for m, sweep in enumerate(sweeps):
                points = []
                for cell in sensitivity[sweep.name].values():
                    pairs = [(value["received B/s"](r), value[metric](r)) for label, r in cell["closed"].items()
                             if _head_of(label) == head]
                    pairs = [p for p in pairs if None not in p]
                    if pairs:
                        points.append((statistics.mean(x for x, _ in pairs), statistics.mean(y for _, y in pairs)))
                if points:
                    ax.plot(*zip(*points), marker="os^v"[m % 4], linestyle="", color=f"C{k}",
                            label=f"{head}: {sweep.name}" if metric == V2X_METRICS[0] else None)
        for k, twin in enumerate(twins, start=len(heads)):
            values = [v for v in (value[metric](r) for r in twin_rows[twin]) if v is not None]
            if values:
                ax.axhline(statistics.mean(values), color=f"C{k}", linestyle="--",
                           label=f"{twin} (no link)" if metric == V2X_METRICS[0] else None)
        for name, bps in PAPER_BPS:
            ax.axvline(bps, color="grey", linewidth=0.8)
            ax.annotate(name, (bps, 1.0), xycoords=("data", "axes fraction"), rotation=90, fontsize="x-small",
                        va="top", ha="right", color="grey")
        # symlog, not log: a level that lets nothing through (a cap below one message) receives
        # 0 B/s, and that point is the cap's answer
        ax.set_xscale("symlog", linthresh=100.0)
        ax.set_xlim(-10.0, 3e8)
        ax.set_xlabel("received bytes / s")
        ax.set_title(metric)
    fig.legend(fontsize="x-small", loc="lower center", ncol=3, bbox_to_anchor=(0.5, -0.02))
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def training_table(cost: dict[str, dict]) -> list[str]:
    """The train phase's cost (``runner.training_cost``): hours of training and of collection
    per head, summed over its seeds, the expert's shared episodes, and the total."""
    def hours(seconds: float) -> str:
        return f"{seconds / 3600:.2f}"

    lines = ["## Training phase", "",
             "Wall time on this machine, as each round's training and each collection recorded it (a chain "
             "carried on from kept rounds collects its data again: that time is counted).", "",
             "| head | seeds | rounds | training h | collection h | total h |", "|---|---|---|---|---|---|"]
    total, unknown = 0.0, 0
    for head, seeds in cost.items():
        if head == "expert-data":
            continue
        train, collect = sum(c["train_s"] for c in seeds.values()), sum(c["collect_s"] for c in seeds.values())
        total, unknown = total + train + collect, unknown + sum(c["unknown"] for c in seeds.values())
        lines.append(f"| {head} | {len(seeds)} | {sum(c['rounds'] for c in seeds.values())} | {hours(train)} | "
                     f"{hours(collect)} | {hours(train + collect)} |")
    shared = cost.get("expert-data", {"collect_s": 0.0, "unknown": 0})
    total, unknown = total + shared["collect_s"], unknown + shared["unknown"]
    lines += [f"| expert episodes (round 0, shared) | | | | {hours(shared['collect_s'])} | {hours(shared['collect_s'])} |", "",
              f"Total: **{hours(total)} h**" + (f" and {unknown} round(s) or collection(s) whose time was not kept "
                                               "(finished before times were recorded)." if unknown else "."), ""]
    return lines


PAIRED_METRICS = (("success", "success"), ("collision", "collisions"), ("offroad", "off-road"))


@dataclass(frozen=True)
class Question:
    """A question the report answers from ``head`` paired with ``reference`` (``runner.
    paired_results``) on the episodes where ``metric`` is 1: ``answers`` says what it is when
    the reference has more of them at exact McNemar p < ``ALPHA``, when it has fewer, and when
    the two do not separate."""

    title: str
    head: str
    reference: str
    metric: str
    answers: tuple[str, str, str]


ALPHA = 0.05
QUESTIONS = (
    Question("MAP's collision weakness (the paper: MAP collides more than UniV2X)", "univ2x-head", "map", "collision",
             ("reproduces: MAP collides more", "reversed: MAP collides less", "not separable")),
    Question("the collision-aware MAP as its fix", "map-occ", "map", "collision",
             ("fixes it: the collision-aware MAP collides less", "worse: the collision-aware MAP collides more", "not separable")),
)


def question_lines(comparisons: dict[str, list[tuple[str, str, int | str, RunComparison]]]) -> list[str]:
    """One line per question and family where the pair was driven: the reference's and the
    head's counts, the discordant episodes, p and the answer, on the seeds pooled where the
    seeds shared the episodes, else one line per training seed."""
    lines = []
    for q in QUESTIONS:
        for family, rows in comparisons.items():
            pairs = {seed: c for head, ref, seed, c in rows if (head, ref) == (q.head, q.reference)}
            for seed in [POOLED] if POOLED in pairs else list(pairs):
                r = next(r for r in pairs[seed].rates if r.name == q.metric)
                answer = q.answers[2] if r.p >= ALPHA else q.answers[0] if r.a > r.b else q.answers[1]
                lines.append(f"- {q.title}, {family}: {q.reference} {r.a} and {q.head} {r.b} of {len(pairs[seed].paired)} "
                             f"episodes ({'seeds pooled' if seed == POOLED else f'training seed {seed}'}; only {q.reference} "
                             f"{r.only_a}, only {q.head} {r.only_b}; exact McNemar p = {r.p:.2g}): **{answer}** at p < {ALPHA:g}.")
    return lines


def paired_table(family: str, comparisons: list[tuple[str, str, int | str, RunComparison]]) -> list[str]:
    """Each head against its reference on the same episodes (``runner.paired_results``; a
    seed ``pooled``: the seeds pooled): for success, collisions and off-road, the count with
    each, the discordant episodes and the exact McNemar p."""
    if not comparisons:
        return []
    header = " | ".join(f"{label} A → B | only A / only B | p" for _, label in PAIRED_METRICS)
    lines = [f"### {family}: paired by episode (A the reference, B the head; exact McNemar test)", "",
             f"| B | A | seed | episodes | {header} |", "|---|---|---|---|" + "---|" * (3 * len(PAIRED_METRICS))]
    for head, ref, seed, c in comparisons:
        rates = {r.name: r for r in c.rates}
        cells = [f"{r.a} → {r.b} | {r.only_a} / {r.only_b} | {r.p:.2g}" for r in (rates[name] for name, _ in PAIRED_METRICS)]
        lines.append(f"| {head} | {ref} | {seed} | {len(c.paired)} | " + " | ".join(cells) + " |")
    return lines + [""]


def write_report(suite: Suite, path: Path, closed: dict[str, dict[str, dict]], opened: dict[str, dict[str, dict]],
                 commands: list[str], versions: dict[str, str], sensitivity: dict[str, dict] | None = None,
                 training: dict[str, dict] | None = None, paired: dict[str, list] | None = None) -> Path:
    """STUDY.md at ``path`` and its figures beside it (``figures/``); ``sensitivity`` as
    ``runner.sensitivity_phase`` returns it, ``training`` as ``runner.training_cost`` does,
    ``paired`` as ``runner.paired_results`` does."""
    path = Path(path)
    recipe = suite.recipe
    lines = [f"# Study `{suite.name}`", "",
             "Written by the run: " + "; ".join(f"`{c}`" for c in commands) + ".",
             "" if not suite.note else f"\n**{suite.note}.**\n",
             "## What was run", "",
             f"- Heads: {', '.join(suite.heads)}, each "
             + ("driving the weights it ships (`policies/map/checkpoints/`, model card; rows `<head>/seed0`), made by "
                if suite.shipped_weights else "trained by ")
             + f"recipe `{recipe.name}` (`map_sim/study/recipe.py`; config "
             f"`{recipe.config}`, plan head `{recipe.plan_head}`"
             + (f" with σ and ρ supervised by a Gaussian NLL at weight {recipe.gaussian_nll:g}" if recipe.gaussian_nll else "")
             + f", DAgger labels by `{recipe.labeller}`) on "
             f"`{suite.train_scenario}`'s train split, training seeds {', '.join(map(str, suite.training_seeds))}"
             + "".join(f"; {h} by its own recipe `{suite.recipe_of(h).name}` (config `{suite.recipe_of(h).config}`, "
                       f"{len(suite.recipe_of(h).rounds)} round(s))" for h in suite.heads if suite.recipe_of(h) is not recipe) + ".",
             f"- Baselines: {', '.join(suite.baselines) or 'none'}.",
             f"- Closed loop: {suite.episodes} test episodes of {', '.join(f for f in suite.families if not replayed_family(f))} "
             + ("per cell, shared by each head's training seeds" if suite.share_episodes else "per row")
             + f"; open loop: the expert's first {suite.openloop_episodes} test episodes of each of them, exported as "
             "SPD replays" + "".join(f"; {f}: those of {replayed_family(f)} replayed closed loop"
                                     for f in suite.families if replayed_family(f)) + ".",
             "- Versions: " + ", ".join(f"{k} {v}" for k, v in sorted(versions.items())) + ".", "",
             "| round | collections (name: episodes from seed) | epochs | lr | shift px | from |", "|---|---|---|---|---|---|"]
    for k, r in enumerate(recipe.rounds):
        data = (", ".join(f"{c.name}: {c.episodes} from {c.seed}" for c in r.collections) or "none") + window_note(r.train_on)
        lines.append(f"| {k} | {data} | {r.epochs} | {r.lr:g} | {r.shift_px} | {'round ' + str(k - 1) if r.fine_tune else 'scratch'} |")
    lines += [""] + (training_table(training) if training is not None else []) + ["## Results", ""]
    rankings = []
    for family in suite.families:
        source = replayed_family(family)
        if source is not None:
            lines += [f"### {family}: the exported test episodes of {source} replayed closed loop", "",
                      f"The scenes of {source}'s open-loop table below, driven instead of scored: the open-loop and "
                      "closed-loop rankings of this family compare identical inputs.", ""]
        if family in closed:
            lines += closed_tables(family, closed[family]) + paired_table(family, (paired or {}).get(family, []))
            lines += alpha_table(family, closed[family])
            figure = alpha_figure(path.parent / "figures" / f"{family}-alpha.png", family, closed[family])
            if figure:
                lines += [f"![{family}: MAP's α by command and speed]({figure.relative_to(path.parent)})", ""]
        if family in opened:
            lines += open_tables(family, opened[family])
        open_loop = opened.get(source or family)  # a replay family's open loop is its source's
        if family in closed and open_loop is not None:
            figure = l2_collision_figure(path.parent / "figures" / f"{family}-l2-vs-collision.png", family,
                                         closed[family], open_loop)
            lines += [f"![{family}: open-loop L2 against closed-loop collision rate]({figure.relative_to(path.parent)})", ""]
            rankings += ranking_lines(family, head_means(closed[family], open_loop))
    answered = question_lines(paired or {})
    if answered:
        lines += ["## The paper's questions, closed loop", "",
                  f"Each line is its own test at p < {ALPHA:g}, not corrected for the {len(answered)} lines here: "
                  "an answer that holds on one family alone is a lead, not a finding.", "", *answered, ""]
    if rankings:
        lines += ["## Open-loop against closed-loop ranking", "", *rankings, ""]
    if sensitivity:
        kinds = [kind for kind, present in (
            ("corrupted ego status", any(s.open_loop for s in suite.sweeps)),
            ("degraded map perception", any(not s.open_loop and not s.v2x for s in suite.sweeps)),
            ("the V2X link", any(s.v2x for s in suite.sweeps))) if present]
        seeds = suite.sweep_seeds if suite.sweep_seeds is not None else suite.training_seeds
        lines += ["## Sensitivity: " + ", ".join(kinds[:-1]) + (" and " if len(kinds) > 1 else "") + kinds[-1], "",
                  "The expert is left out (its plans read the ground truth). Heads: "
                  + ("mean ± sd across training seeds" if len(seeds) > 1 else
                     f"training seed {', '.join(map(str, seeds))} only (± 0 for one seed)")
                  + ("" if suite.sweep_heads is None else
                     f"; the ego-status and map sweeps run {', '.join(suite.sweep_heads)}, the V2X sweeps the cooperative heads")
                  + ". The unperturbed level is one run, shared by every sweep that starts from it.", ""]
        by_name = {sweep.name: sweep for sweep in suite.sweeps}
        for name, cells in sensitivity.items():
            lines += sweep_table(by_name[name], cells, suite.sweep_family, suite.sweep_episodes)
            figure = sweep_figure(path.parent / "figures" / f"sweep-{name}.png", by_name[name], cells)
            lines += [f"![{name}: degradation curves]({figure.relative_to(path.parent)})", ""]
        if any(by_name[name].v2x for name in sensitivity):
            figure = v2x_figure(path.parent / "figures" / "v2x-cost.png", suite, sensitivity,
                                closed.get(suite.sweep_family, {}))
            lines += ["### The V2X link: what the cooperative heads get for the bytes they receive", "",
                      "Each point is one level of a V2X sweep (latency, loss, bursty loss, bandwidth cap), its x the bytes "
                      "per second the head received there; dashed lines are the no-fusion twins (0 B/s: each twin's "
                      f"closed-loop row on {suite.sweep_family}, {suite.episodes} test episodes, of which the sweep's "
                      f"{suite.sweep_episodes} are the first), grey lines the "
                      "paper's transmission costs (its Table 1). The heads were trained over an ideal link.", "",
                      f"![V2X: metrics against received bytes per second]({figure.relative_to(path.parent)})", ""]
    lines += ["## Suite definition", "", "```json", json.dumps(asdict(suite), indent=2), "```", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path
