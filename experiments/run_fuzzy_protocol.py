"""Run the fuzzy-switch protocol of each game through the CLI; write docs/RESULTS-fuzzy.md from the store.

Per game: pre-train FACL in the nominal env, train the learning switch under periodic changes, then test the
pre-trained policy on the paper's scripted changes with the trained switch (facl-adaptive, frozen), with
learning never on, and with the threshold switch. Usage (from the repository root):

    python experiments/run_fuzzy_protocol.py [--games hallway ball territory] [--db out/fuzzy/protocol.db]
    python experiments/run_fuzzy_protocol.py --report-only      # rewrite the report from a finished store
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
STAGES = ("pretrain", "switch", "test-adaptive", "test-never", "test-threshold")
TESTS = ("adaptive", "never", "threshold")
GAMES = {"hallway": "hallway", "ball": "ball-balance", "territory": "territory"}
WINDOW = 100  # the paper's running success rate: the last 100 episodes
AFTER = 500  # episodes after a change over which mean success is compared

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


def run_game(game: str, db: str) -> dict[str, float]:
    """Run the five stages of one game; return the wall time of each."""
    walls = {}
    for stage in STAGES:
        cfg = CONFIGS / f"{game}-{stage}.toml"
        t0 = time.perf_counter()
        summary = rltool("run", "--config", str(cfg), "--db", db)
        walls[stage] = time.perf_counter() - t0
        print(f"{game:9s} {stage:15s} run {summary['run_id']:4d} {walls[stage]:7.1f} s", flush=True)
    return walls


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
        if dropped:
            low = int(np.argmax(stretch_rate < before - 1e-9))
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


def _se_diff(p: float, q: float, n: int) -> float:
    """Standard error of the difference of two success rates, each over ``n`` episodes."""
    return math.sqrt((p * (1 - p) + q * (1 - q)) / n) if n > 0 else float("nan")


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
        for row, base in zip(rows_ad, per["never"][0], strict=True):
            if row["dropped"]:
                fl = row["first_learning"]
                ok = fl is not None and fl <= 20
                checks.append(f"- {game}/{a}: change {row['change']} dropped success; learning on after "
                              f"{_fmt(fl)} episodes (≤ 20): **{'yes' if ok else 'NO'}**")  # fmt: skip
            ok = row["mean_success_after"] >= base["mean_success_after"] - 1e-12
            p, q = row["mean_success_after"], base["mean_success_after"]
            se = _se_diff(p, q, row["n_after"])
            checks.append(
                f"- {game}/{a}: change {row['change']}: adaptive mean success "
                f"{p:.3f} ≥ never {q:.3f}: **{'yes' if ok else 'NO'}** "
                f"(difference {p - q:+.3f}, standard error {se:.3f})"
            )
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
        '(`*-test-threshold.toml`). "first learning after" counts episodes from the change (0 = the changed '
        'episode itself); "episodes to regain" counts from the change to the first episode whose '
        "running rate is "
        "back at the rate before the change (– when it never dropped or never came back).",
        "",
        "## Acceptance",
        "",
        *checks,
        "",
        "## Reading the results",
        "",
        "- The switch learns whatever Eq. 18 scores higher (docs/FUZZY.md, \"Why the switch settings differ per "
        'game\"). Ball: learning episodes have the larger TD std, so with the paper\'s a = d = 0.1 the switch '
        "stays off while nothing changes and turns on after the change that matters, as in the paper. "
        "Hallway: the same with this project's a, d and γ. Territory: learning episodes score higher in every "
        "regime (the critic, α = 0.5, tracks the TD within the episode), so the switch is charged a learning "
        "cost (`switch_cost`, 0.55, not in the paper): the invader's switch then stays off while nothing "
        "changes and turns on within a few episodes of each goal move; the defender's, trained while the goal "
        "moves every 500 episodes, turns on early in its training and is never tried off again (its gain "
        "from learning while the goal stays put, about 0.50, is close to the cost); the defender's success "
        "is higher for it, the invader's lower after the first goal move.",
        "- Hallway adaptation explores with σ = 0.1 N instead of the pre-training's 1.0 (`sigma` in the "
        "switch and test configs): with σ = 1 a learning episode succeeds about 0.3 less often than a greedy "
        "one and the adaptive agent lost 0.09-0.22 of mean success to `never`. With σ = 0.1 the differences "
        "are within about one standard error either way: the changes cost the pre-trained policy up to "
        "0.16 of success (the `never` rows), and 500 episodes of gentle learning recover no measurable part "
        "of it (the paper's agents were back at 100 % within 184 games).",
        "- The hallway pre-training stays below 0.9. Every greedy failure is one agent arriving alone (none "
        "runs out of time), almost all within one step's travel of the partner: a near miss of the "
        "same-step rule, which needs the agents within a few centimetres while the partner-position MFs "
        "are 4 m wide (measurements and the settings tried: docs/FUZZY.md, \"Hallway pre-training\"). No "
        "reward, termination or range bug was found.",
        "- Ball, change at 1500: the adaptive agents succeed in one episode fewer of 500 than `never`.",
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
    args = p.parse_args()
    os.makedirs(os.path.dirname(args.db), exist_ok=True)
    walls_file = Path(args.db).with_suffix(".walls.json")
    walls = json.loads(walls_file.read_text()) if walls_file.exists() else {}
    if not args.report_only:
        for game in args.games:
            walls[game] = run_game(game, args.db)
            walls_file.write_text(json.dumps(walls, indent=1))
    write_report(args.db, walls, Path(args.out), [g for g in GAMES if g in walls])


if __name__ == "__main__":
    main()
