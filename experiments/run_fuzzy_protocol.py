"""Run the fuzzy-switch protocol of each game through the CLI; write docs/RESULTS-fuzzy.md from the store.

Per game: pre-train FACL in the nominal env, train the learning switch under periodic changes, then test the
pre-trained policy on the paper's scripted changes with the trained switch (facl-adaptive, frozen), with
learning never on, and with the threshold switch. Usage (from the repository root):

    python experiments/run_fuzzy_protocol.py [--games hallway ball territory] [--db out/fuzzy/protocol.db]
    python experiments/run_fuzzy_protocol.py --report-only      # rewrite the report from a finished store
    python experiments/run_fuzzy_protocol.py --extras-only      # add only the diagnostic tests (EXTRAS)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "experiments" / "fuzzy"
STAGES = ("pretrain", "switch", "test-adaptive", "test-never", "test-threshold", "test-always")
TESTS = ("adaptive", "never", "threshold", "always")
GAMES = {"hallway": "hallway", "ball": "ball-balance", "territory": "territory"}
WINDOW = 100  # the paper's running success rate: the last 100 episodes
# Replicates of the adaptive and `never` tests with other seeds (start states and noise), beside the
# configs' own seed: the comparison of mean success after each change is made over all of them.
REPLICATE_SEEDS = (101, 102, 103, 104, 105)
REPLICATED = ("adaptive", "never", "always")  # always: what learning in every episode gains, for reference
AFTER = 500  # episodes after a change over which mean success is compared
# Diagnostic tests beside the protocol: (game, name, config stage, extra CLI args, the agent it is about).
# Territory: the defender's adaptive test against an invader that does not learn (frozen), to tell the
# defender's own adaptation from the invader's, which costs the defender captures.
EXTRAS = {
    "territory": [("test-adaptive-invader-frozen", "test-adaptive", ("--set", "frozen=invader"), "defender")],
}

PAPER = {
    "hallway": "b → 0.01 at 501: first learning at 514 (13 episodes), 3 learning episodes. m → 0.5, "
    "b → 0.05 at 1001: learning the very next episode, 184 games to adapt. m → 1.4 at 1501: learning "
    "on and off until 2034, 134 learning episodes. Success back to 100 %.",
    "ball": "1-1500: 47 learning episodes. Change at 1500: first learning after 8 episodes, 46 learning "
    "episodes, success down to 94 %, 119 episodes to regain 100 %. Change at 2500: first learning after 2 "
    "episodes, 31 learning episodes, success down to 89 %. Without learning the agents still succeed about "
    "half the time.",
    "territory": "First 1000 episodes: learning on in 5. After the goal moves (1000, 2000) the switch turns "
    "learning on and off many times; the invader's TD mean returns to about 0.",
}


def rltool(*args: str) -> dict:
    """Run the rltool CLI and return its --json summary."""
    exe = Path(sys.executable).with_name("rltool")
    out = subprocess.run(
        [str(exe), *args, "-q", "--json"], check=True, capture_output=True, text=True, cwd=ROOT
    )
    return json.loads(out.stdout)


def replicate_name(game: str, test: str, seed: int) -> str:
    """Run name of a replicate test."""
    return f"fuzzy-{game}-test-{test}-s{seed}"


def run_game(game: str, db: str) -> dict[str, float]:
    """Run the five stages of one game and the replicate tests; return the wall time of each stage."""
    walls = {}
    for stage in STAGES:
        cfg = CONFIGS / f"{game}-{stage}.toml"
        t0 = time.perf_counter()
        summary = rltool("run", "--config", str(cfg), "--db", db)
        walls[stage] = time.perf_counter() - t0
        print(f"{game:9s} {stage:15s} run {summary['id']:4d} {walls[stage]:7.1f} s", flush=True)
    t0 = time.perf_counter()
    for seed in REPLICATE_SEEDS:
        for test in REPLICATED:
            cfg = CONFIGS / f"{game}-test-{test}.toml"
            rltool("run", "--config", str(cfg), "--db", db, "--seed", str(seed), "--name",
                   replicate_name(game, test, seed))  # fmt: skip
    walls["replicate tests"] = time.perf_counter() - t0
    print(f"{game:9s} {'replicates':15s} {len(REPLICATE_SEEDS) * len(REPLICATED)} runs "
          f"{walls['replicate tests']:7.1f} s", flush=True)  # fmt: skip
    walls.update(run_extras(game, db))
    return walls


def run_extras(game: str, db: str) -> dict[str, float]:
    """The game's diagnostic tests (EXTRAS), on the configs' seed and the replicate seeds."""
    walls = {}
    for name, stage, extra, _agent in EXTRAS.get(game, []):
        t0 = time.perf_counter()
        cfg = CONFIGS / f"{game}-{stage}.toml"
        seed = int(tomllib.loads(cfg.read_text())["seed"])
        for s in (seed, *REPLICATE_SEEDS):
            run_name = f"fuzzy-{game}-{name}" if s == seed else f"fuzzy-{game}-{name}-s{s}"
            rltool("run", "--config", str(cfg), "--db", db, "--seed", str(s), "--name", run_name, *extra)
        walls[name] = time.perf_counter() - t0
        print(f"{game:9s} {name:15s} {1 + len(REPLICATE_SEEDS)} runs {walls[name]:7.1f} s", flush=True)
    return walls


def extra_rows(store: object, game: str, changes: list[int], never_id: int) -> list[str]:
    """Markdown of each diagnostic test of the game: mean success after each change against `never`."""
    from rltool.store import read

    lines = []
    for name, stage, extra, agent in EXTRAS.get(game, []):
        try:
            primary = read.resolve_run(store, f"fuzzy-{game}-{name}")
        except Exception:  # noqa: BLE001 - not run yet (an older store): no section
            continue
        seeds = [int(read.run(store, primary)["seed"]), *REPLICATE_SEEDS]
        pairs = []
        for s, ref in zip(seeds, [None, *REPLICATE_SEEDS], strict=True):
            test = primary if ref is None else read.resolve_run(store, f"fuzzy-{game}-{name}-s{s}")
            base = never_id if ref is None else read.resolve_run(store, replicate_name(game, "never", s))
            pairs.append([_after(store, test, agent, changes), _after(store, base, agent, changes)])
        lines += [f"**{agent}**, diagnostic `{name}` (`{game}-{stage}.toml` with `{' '.join(extra)}`): mean "
                  f"success over the {AFTER} episodes after each change, {len(seeds)} test seeds", "",
                  "| change at | this test | never | difference (paired) | seeds with this test ≥ never |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for k, c in enumerate(changes):
            x = np.array([p[0][k] for p in pairs])
            y = np.array([p[1][k] for p in pairs])
            (mx, sx), (my, sy), (md, sd) = _mean_se(x), _mean_se(y), _mean_se(x - y)
            lines.append(f"| {c} | {mx:.3f} ± {sx:.3f} | {my:.3f} ± {sy:.3f} | {md:+.3f} ± {sd:.3f} | "
                         f"{int((x >= y - 1e-12).sum())} of {len(x)} |")  # fmt: skip
        lines.append("")
    return lines


def _after(store: object, run_id: int, agent: str, changes: list[int]) -> list[float]:
    """Mean success of ``agent`` over the AFTER episodes after each change."""
    from rltool.store import read

    e = read.episodes(store, run_id)
    e = e[e["agent"] == agent]
    success = e["success"].astype(bool).to_numpy()
    learning = e["learning"].fillna(False).astype(bool).to_numpy()
    return [row["mean_success_after"] for row in change_metrics(success, learning, changes)]


# ---------------------------------------------------------------------------------------
# Metrics (pure functions over per-episode arrays of one agent, episode i at index i − 1)
# ---------------------------------------------------------------------------------------
def running_rate(success: np.ndarray, window: int = WINDOW) -> np.ndarray:
    """Success rate over the last ``window`` episodes (fewer at the start), shape (n,)."""
    c = np.cumsum(np.concatenate([[0.0], success.astype(float)]))
    idx = np.arange(1, len(success) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def change_metrics(success: np.ndarray, learning: np.ndarray, changes: list[int]) -> list[dict]:
    """Per change (1-based episode): delay to first learning, learning episodes, drop and recovery."""
    n = len(success)
    rate = running_rate(success)
    bounds = [*changes, n + 1]
    rows = []
    for k, start in enumerate(changes):
        end = bounds[k + 1]  # first episode of the next stretch
        before = float(rate[start - 2]) if start >= 2 else float("nan")
        stretch_rate = rate[start - 1 : end - 1]
        on = np.flatnonzero(learning[start - 1 : end - 1])
        dropped = bool(stretch_rate.min() < before - 1e-9)
        regain = None
        if dropped:  # back at the old rate after the minimum (as rltool analyze's "recovered after")
            low = int(np.argmin(stretch_rate))
            back = np.flatnonzero(stretch_rate[low:] >= before - 1e-9)
            regain = int(low + back[0]) + 1 if len(back) else None
        rows.append({
            "change": start,
            "first_learning": int(on[0]) if len(on) else None,
            "learning_episodes": int(len(on)),
            "rate_before": before,
            "min_rate": float(stretch_rate.min()),
            "dropped": dropped,
            "episodes_to_regain": regain,
            "mean_success_after": float(success[start - 1 : min(start - 1 + AFTER, n)].mean()),
            "n_after": int(min(start - 1 + AFTER, n) - (start - 1)),
        })  # fmt: skip
    return rows


# ---------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------
def budgets(game: str) -> str:
    """The episode budget of each stage of ``game``, read from its configs."""
    parts = []
    for stage in STAGES:
        with open(CONFIGS / f"{game}-{stage}.toml", "rb") as f:
            parts.append(f"{stage} {tomllib.load(f)['episodes']:,}")
    return "Budgets (episodes): " + ", ".join(parts) + "."


def _mean_se(x: np.ndarray) -> tuple[float, float]:
    """Mean and its standard error (ddof = 1) over seeds."""
    return float(x.mean()), float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else float("nan")


def replicate_rows(store: object, game: str, agent: str, changes: list[int], primary: dict[str, int]) -> dict:
    """Per test, per change: mean success over the AFTER episodes after it, one value per seed."""
    from rltool.store import read

    out: dict[str, dict[int, list[float]]] = {t: {c: [] for c in changes} for t in REPLICATED}
    seeds = []
    for t in REPLICATED:
        ids = [primary[t]] + [read.resolve_run(store, replicate_name(game, t, s)) for s in REPLICATE_SEEDS]
        if t == REPLICATED[0]:
            seeds = [int(read.run(store, i)["seed"]) for i in ids]
        for run_id in ids:
            for c, value in zip(changes, _after(store, run_id, agent, changes), strict=True):
                out[t][c].append(value)
    return {"seeds": seeds, **out}


def _fmt(x: object) -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return "–" if x != x else f"{x:.3f}"
    return str(x)


def game_report(store: object, game: str, walls: dict[str, float] | None) -> tuple[list[str], list[str]]:
    """Markdown lines of one game's section, and its acceptance lines."""
    from rltool.store import read

    lines = [f"## {game}", ""]
    checks = []
    ids = {s: read.resolve_run(store, f"fuzzy-{game}-{s}") for s in STAGES}
    pre = read.episodes(store, ids["pretrain"])
    agents = list(dict.fromkeys(pre["agent"]))
    never = read.episodes(store, ids["test-never"])
    changes = [int(e) for e in read.events(store, ids["test-never"], kind="change")["episode"]]
    first_change = changes[0]
    lines.append(f"Pre-training: {len(pre) // len(agents)} episodes (run {ids['pretrain']}). {budgets(game)}")
    lines.append("")
    lines.append("| agent | success, last 100 training episodes (exploring) | greedy success, episodes 1–"
                 f"{first_change - 1} of the `never` test |")  # fmt: skip
    lines.append("|---|---|---|")
    for a in agents:
        s_pre = pre[pre["agent"] == a]["success"].astype(float).to_numpy()[-100:].mean()
        s_greedy = never[never["agent"] == a]["success"].astype(float).to_numpy()[: first_change - 1].mean()
        lines.append(f"| {a} | {s_pre:.2f} | {s_greedy:.2f} |")
        if game != "territory" and a == agents[0]:
            ok = s_greedy >= 0.9
            checks.append(
                f"- {game}: greedy success after pre-training {s_greedy:.2f} ≥ 0.9: "
                f"**{'yes' if ok else 'NO'}**"
            )
    if game == "territory":
        lines.append("")
        lines.append("Territory success: the invader's is reaching the goal, the defender's is a capture.")
    lines.append("")
    tests = {t: read.episodes(store, ids[f"test-{t}"]) for t in TESTS}
    for a in agents:
        lines.append(
            f"**{a}** — per change of the test (episodes counted from the change; success rate = last 100)"
        )
        lines.append("")
        lines.append("| learning | change at | first learning after | learning episodes | rate before | "
            "min rate | "
                     f"episodes to regain | mean success, {AFTER} after |")  # fmt: skip
        lines.append("|---|---|---|---|---|---|---|---|")
        per = {}
        for t in TESTS:
            e = tests[t][tests[t]["agent"] == a]
            success = e["success"].astype(bool).to_numpy()
            learning = e["learning"].fillna(False).astype(bool).to_numpy()
            per[t] = (change_metrics(success, learning, changes), learning)
            for row in per[t][0]:
                lines.append(
                    f"| {t} | {row['change']} | {_fmt(row['first_learning'])} | {row['learning_episodes']} | "
                    f"{_fmt(row['rate_before'])} | {_fmt(row['min_rate'])} | "
                    f"{_fmt(row['episodes_to_regain'])} | "
                    f"{_fmt(row['mean_success_after'])} |"
                )
            stationary = int(learning[: first_change - 1].sum())
            lines.append(f"| {t} | before {first_change} | – | {stationary} (stationary) | | | | |")
        lines.append("")
        rows_ad, learn_ad = per["adaptive"]
        frac = learn_ad[: first_change - 1].mean()
        checks.append(f"- {game}/{a}: learning on in {frac:.1%} of the episodes before the first change "
            "(≤ 10 %): "
                      f"**{'yes' if frac <= 0.10 else 'NO'}**")  # fmt: skip
        rep = replicate_rows(store, game, a, changes, {t: ids[f"test-{t}"] for t in REPLICATED})
        lines.append(f"**{a}** — mean success over the {AFTER} episodes after each change, over "
                     f"{len(rep['seeds'])} test seeds ({', '.join(map(str, rep['seeds']))}; the first is the "
                     "run above): mean ± standard error over seeds")  # fmt: skip
        lines.append("")
        lines.append("| change at | adaptive | never | adaptive − never (paired) | seeds with adaptive ≥ never | "
                     "always (reference) | always − never (paired) |")  # fmt: skip
        lines.append("|---|---|---|---|---|---|---|")
        for row, base in zip(rows_ad, per["never"][0], strict=True):
            c = row["change"]
            ad, nv, al = (np.array(rep[t][c]) for t in ("adaptive", "never", "always"))
            (ma, sa), (mn, sn), (md, sd) = _mean_se(ad), _mean_se(nv), _mean_se(ad - nv)
            (mal, sal), (mdl, sdl) = _mean_se(al), _mean_se(al - nv)
            wins = int((ad >= nv - 1e-12).sum())
            lines.append(f"| {c} | {ma:.3f} ± {sa:.3f} | {mn:.3f} ± {sn:.3f} | {md:+.3f} ± {sd:.3f} | "
                         f"{wins} of {len(ad)} | {mal:.3f} ± {sal:.3f} | {mdl:+.3f} ± {sdl:.3f} |")  # fmt: skip
            if row["dropped"]:
                fl = row["first_learning"]
                ok = fl is not None and fl <= 20
                checks.append(f"- {game}/{a}: change {row['change']} dropped success; learning on after "
                              f"{_fmt(fl)} episodes (≤ 20): **{'yes' if ok else 'NO'}**")  # fmt: skip
            ok = ma >= mn - 1e-12
            p, q = row["mean_success_after"], base["mean_success_after"]
            checks.append(
                f"- {game}/{a}: change {c}: adaptive mean success {ma:.3f} ≥ never {mn:.3f} over "
                f"{len(ad)} test seeds: **{'yes' if ok else 'NO'}** (paired difference {md:+.3f} ± {sd:.3f}; "
                f"seed {rep['seeds'][0]} alone {p:.3f} against {q:.3f})"
            )
        lines.append("")
    lines += extra_rows(store, game, changes, ids["test-never"])
    lines.append(f"Paper (section 6): {PAPER[game]}")
    lines.append("")
    if walls:
        total = sum(walls.values())
        lines.append(
            "Wall time: " + ", ".join(f"{s} {w:.0f} s" for s, w in walls.items()) + f"; total {total:.0f} s."
        )
        lines.append("")
    return lines, checks


def write_report(db: str, walls: dict[str, dict[str, float]], out: Path, games: list[str]) -> None:
    """Write the results document from the store."""
    from rltool.store.db import open_store

    store = open_store(db)
    body, checks = [], []
    for game in games:
        lines, c = game_report(store, game, walls.get(game))
        body += lines
        checks += c
    head = [
        "# Results: fuzzy actor-critic with a TD-driven learning switch",
        "",
        'From actual runs of the protocol of "An Adaptable Fuzzy Reinforcement Learning Method for '
        'Non-Stationary Environments" (configs in `experiments/fuzzy/`). Reproduce with:',
        "",
        "    python experiments/run_fuzzy_protocol.py --games " + " ".join(games),
        "",
        "Each game: pre-train (`*-pretrain.toml`), train the switch under periodic changes "
        "(`*-switch.toml`), then "
        "test the pre-trained policy on the paper's scripted changes with the frozen trained switch "
        "(`*-test-adaptive.toml`), with learning never on (`*-test-never.toml`) and with the "
        "threshold switch "
        '(`*-test-threshold.toml`), and, for reference, with learning in every episode (`*-test-always.toml`). '
        '"first learning after" counts episodes from the change (0 = the changed '
        'episode itself); "episodes to regain" counts from the change to the first episode whose '
        "running rate is "
        "back at the rate before the change after its minimum, as `rltool analyze`'s \"recovered after\" "
        "(– when it never dropped or never came back).",
        "",
        "## Acceptance",
        "",
        *checks,
        "",
        "## Reading the results",
        "",
        "- The comparison of mean success after each change is made over six test seeds (the configs' seed "
        "and 101-105: other start states and noise, the same pre-trained policy and frozen switch); the "
        "detailed tables above are the configs' seed. The one clear gain is hallway's after the change at "
        "1001 (m → 0.5, b → 0.05): +0.022 ± 0.008, better than `never` with all six seeds. Elsewhere adaptive "
        "and `never` differ by less than two standard errors of their paired difference, and `≥` is decided "
        "by the third decimal.",
        "- What learning could gain at all is the `always` column (learning in every episode, same seeds). "
        "Hallway: learning costs 0.022 ± 0.006 after the harmless change at 501 and gains little after the "
        "others (+0.007 ± 0.012, −0.000 ± 0.014); the switch does better than both `always` and `never`: it "
        "learns in 40 of the 500 episodes after 501, in 276 after 1001 (from the next episode on) and in 44 "
        "after 1501 (configs' seed). Ball: +0.035 ± 0.004 "
        "after the change at 1500, and the switch captures none of it: it learns in about 57 of the 500 "
        "episodes, because Eq. 18 scores a learning episode's larger TD std (the exploration noise) lower; "
        "a learning bonus (a negative cost, tried at −0.02, −0.05, −0.1, −0.3) does not help: −0.02 changes "
        "nothing, from −0.05 on a switch stays on in (nearly) every episode. Territory: with both agents "
        "learning in every episode the invader gains (+0.021 ± 0.007 after the first goal move) and the "
        "defender loses (−0.048, −0.196): a capture the invader learns to avoid is the defender's loss, so "
        "the defender's comparison after 2001 (−0.002 ± 0.003) also carries the invader's 61 learning "
        "episodes; a defender cost of 0.82 instead of 0.8 made its switch react only 56 episodes after 2001 "
        "and lose more (−0.006). Measured directly (the diagnostic `test-adaptive-invader-frozen` in the "
        "territory section): against an invader that does not learn, the adaptive defender is ahead of "
        "`never` after both goal moves (5 of 6 seeds each).",
        "- The switch learns whatever Eq. 18 scores higher (docs/FUZZY.md, \"Why the switch settings differ "
        'per game\"). Ball: with the paper\'s a = d = 0.1 it stays off while nothing changes and turns on '
        "after the change that matters, as in the paper. Hallway: the same with this project's a, d, γ and a "
        "learning cost of 0.03. Territory: learning episodes score higher in every regime (the critic, "
        "α = 0.5, tracks the TD within the episode), so each switch is charged a learning cost "
        "(`switch_cost`, not in the paper): 0.55 for the invader, 0.8 for the defender, whose gain from "
        "learning is larger; both then stay off while the goal stays put and turn on within 7 episodes of "
        "each goal move. The costs are tunings from a sweep, reported as such.",
        "- The hallway pre-training stays below 0.9. Every greedy failure is one agent arriving alone (none "
        "runs out of time), almost all within one step's travel of the partner: a near miss of the "
        "same-step rule. The FIS can carry a 0.98 policy (a hand-set PD controller on the partner gap, "
        "`experiments/hallway_reference_policy.py`), but the return discounted at γ = 0.99 ranks the "
        "learned fast policy above that slow, precise one, and FACL learning moves the PD policy towards "
        "the fast one (docs/FUZZY.md, \"Hallway pre-training\"). No reward, termination or range bug was "
        "found.",
        "",
    ]
    if walls:
        total = sum(sum(w.values()) for w in walls.values())
        head += [f"Whole protocol: {total:.0f} s for {', '.join(games)} on this machine.", ""]
    out.write_text("\n".join(head + body) + "\n")
    print(f"wrote {out}")


def main() -> None:
    """Parse arguments, run the games, write the report."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--games", nargs="+", default=list(GAMES), choices=list(GAMES))
    p.add_argument("--db", default=str(ROOT / "out" / "fuzzy" / "protocol.db"))
    p.add_argument("--out", default=str(ROOT / "docs" / "RESULTS-fuzzy.md"))
    p.add_argument("--report-only", action="store_true", help="only rewrite the report from the store")
    p.add_argument("--extras-only", action="store_true",
                   help="run only the diagnostic tests (EXTRAS) into a finished store, then rewrite the report")
    args = p.parse_args()
    os.makedirs(os.path.dirname(args.db), exist_ok=True)
    walls_file = Path(args.db).with_suffix(".walls.json")
    walls = json.loads(walls_file.read_text()) if walls_file.exists() else {}
    if args.extras_only:
        for game in args.games:
            walls.setdefault(game, {}).update(run_extras(game, args.db))
            walls_file.write_text(json.dumps(walls, indent=1))
    elif not args.report_only:
        for game in args.games:
            walls[game] = run_game(game, args.db)
            walls_file.write_text(json.dumps(walls, indent=1))
    write_report(args.db, walls, Path(args.out), [g for g in GAMES if g in walls])


if __name__ == "__main__":
    main()
