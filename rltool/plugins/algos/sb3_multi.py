"""Shared-policy training of SB3 on-policy algorithms on PettingZoo parallel envs.

One policy acts for every agent: the vectorised env has one slot per agent and per game copy
(``n_envs`` copies side by side), so a rollout of ``n_steps`` holds ``n_steps × agents × copies``
agent-steps and ``--steps`` counts agent-steps (SB3's ``total_timesteps``; the run's step count
too).  A game is one episode: with a team reward every slot of a copy reports its TD errors into
that copy's ``team`` row, which is closed once per game.  Periodic evaluation keeps a ``best``
checkpoint beside ``final``; a run started with ``--from`` begins from its parent's weights (and
optimiser state for a surgical stage).

Evaluation games come from two seed blocks: the final evaluation (and ``rltool eval``) plays game k from env seed
``run seed + EVAL_SEED_OFFSET + k``, the periodic evaluation from ``run seed + PERIODIC_EVAL_SEED_OFFSET + k``, so
the best checkpoint is scored on other games than the ones that picked it.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from rltool.api import EVAL_SEED_OFFSET, EVENT_CHECKPOINT, EVENT_LOADED, EVENT_RESOLVED, Params, RunContext, copy_seed
from rltool.context import is_parallel_env
from rltool.errors import RunFailed

TEAM = "team"

#: Periodic evaluation game k is played from env seed ``run seed + PERIODIC_EVAL_SEED_OFFSET + k``: a block apart from
#: the final evaluation's (``EVAL_SEED_OFFSET + k``), so a checkpoint is never picked on the games that score it.
PERIODIC_EVAL_SEED_OFFSET = EVAL_SEED_OFFSET + 500_000


def is_multi_agent(ctx: RunContext) -> bool:
    """True when the run's env is a PettingZoo parallel env (probed once on an unrecorded instance)."""
    make_raw = getattr(ctx, "make_raw_env", None)
    if make_raw is None:
        return False
    env = make_raw()
    try:
        return is_parallel_env(env)
    finally:
        env.close()


# ---------------------------------------------------------------------------------------------
# Parallel env → SB3 VecEnv, one slot per agent
# ---------------------------------------------------------------------------------------------
def _vec_env_base() -> type:
    from stable_baselines3.common.vec_env import VecEnv

    return VecEnv


class GameVecEnv(_vec_env_base()):  # type: ignore[misc]
    """Game copies of a parallel env as one SB3 VecEnv: slot ``c × n_agents + j`` is agent j of copy c.

    Every agent must stay in the game until it ends (true of Pistonball); a finished copy is reset
    at once and its slots report ``done`` with the terminal observation, as SB3 expects.
    """

    def __init__(self, copies: Sequence[Any], *, team: bool) -> None:
        first = copies[0]
        self.copies = list(copies)
        self.agents = list(first.possible_agents)
        self.team = team
        agent = self.agents[0]
        super().__init__(len(copies) * len(self.agents), first.observation_space(agent), first.action_space(agent))
        self._actions: np.ndarray | None = None

    def slot_agent(self, i: int) -> tuple[str, int]:
        """(agent name in the store, copy) of vec slot ``i``; all slots of a copy share one team row."""
        copy, j = divmod(i, len(self.agents))
        return (TEAM if self.team else self.agents[j]), copy

    def _stack(self, obs: dict) -> list[np.ndarray]:
        return [obs[a] for a in self.agents]

    def reset(self) -> np.ndarray:
        """Reset every copy (copy c from seed ``copy_seed(seed, c)`` after :meth:`seed`, as the run's env copies)."""
        base = self._seeds[0]
        out: list[np.ndarray] = []
        for c, env in enumerate(self.copies):
            obs, _ = env.reset(seed=None if base is None else copy_seed(base, c))
            out += self._stack(obs)
        self._reset_seeds()
        return np.stack(out)

    def step_async(self, actions: np.ndarray) -> None:
        """Remember the actions of every slot."""
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """Step every copy; a finished game is reset and its slots carry the terminal observation."""
        assert self._actions is not None
        n = len(self.agents)
        obs_out: list[np.ndarray] = []
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        for c, env in enumerate(self.copies):
            acts = {a: self._actions[c * n + j] for j, a in enumerate(self.agents)}
            obs, rew, terms, truncs, step_infos = env.step(acts)
            over = not env.agents or all(terms.get(a, False) or truncs.get(a, False) for a in self.agents)
            if not over and list(env.agents) != self.agents:
                raise RunFailed("shared-policy training needs every agent in the game until it ends")
            for j, a in enumerate(self.agents):
                rewards[c * n + j] = rew.get(a, 0.0)
                infos[c * n + j] = dict(step_infos.get(a, {}))
            if over:
                terminated = any(terms.values())
                for j, a in enumerate(self.agents):
                    info = infos[c * n + j]
                    info["terminal_observation"] = obs[a]
                    info["TimeLimit.truncated"] = not terminated
                    dones[c * n + j] = True
                obs, _ = env.reset()
            obs_out += self._stack(obs)
        return np.stack(obs_out), rewards, dones, infos

    def close(self) -> None:
        """Close every copy."""
        for env in self.copies:
            env.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """Attribute of the copy behind each slot."""
        return [getattr(self.copies[i // len(self.agents)], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set an attribute on the copies behind the slots."""
        for i in self._get_indices(indices):
            setattr(self.copies[i // len(self.agents)], attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        """Call a method of the copy behind each slot."""
        return [getattr(self.copies[i // len(self.agents)], method_name)(*args, **kwargs)
                for i in self._get_indices(indices)]  # fmt: skip

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        """Slots are never gymnasium-wrapped."""
        return [False for _ in self._get_indices(indices)]


# ---------------------------------------------------------------------------------------------
# Playing games with a trained policy
# ---------------------------------------------------------------------------------------------
def play_game(policy: Any, env: Any, *, seed: int, deterministic: bool) -> dict[str, Any]:
    """One game of a parallel env with the shared policy; returns the team return, length, success, δ.

    δ pools every agent's one-step TD errors from the critic, whose values come from the same
    forward pass as the actions.  The torch RNG is forked and seeded from ``seed``, so a stochastic
    game is the same for the same weights and seed.
    """
    import torch as th

    from rltool.plugins.algos.sb3 import value_of

    pol = policy.policy
    pol.set_training_mode(False)
    with th.random.fork_rng(devices=[]), th.no_grad():
        th.manual_seed(seed)
        obs, _ = env.reset(seed=seed)
        agents = list(env.agents)
        ret, length, success, last = 0.0, 0, None, None
        values, rewards, ends = [], [], []
        while env.agents:
            batch = np.stack([obs[a] for a in agents])
            tensor, _ = pol.obs_to_tensor(batch)
            actions, value, _ = pol(tensor, deterministic=deterministic)
            actions = actions.cpu().numpy()
            if isinstance(policy.action_space, spaces_box()):
                actions = np.clip(actions, policy.action_space.low, policy.action_space.high)
            obs, rew, terms, truncs, infos = env.step({a: actions[j] for j, a in enumerate(agents)})
            values.append(value.cpu().numpy().ravel())
            rewards.append([rew[a] for a in agents])
            ends.append(any(terms.values()))
            ret += float(np.mean(list(rew.values())))
            length += 1
            if all(terms.get(a, False) or truncs.get(a, False) for a in agents):
                success = infos[agents[0]].get("is_success")
                last = np.stack([obs[a] for a in agents])
                break
    if last is None:
        raise RunFailed("the game ended without every agent finishing")
    v = np.stack(values + [value_of(policy, last)])
    r = np.asarray(rewards, dtype=np.float64)
    alive = 1.0 - np.asarray(ends, dtype=np.float64)[:, None]
    deltas = r + policy.gamma * v[1:] * alive - v[:-1]
    return {"return": ret, "length": length, "success": success, "td": deltas.ravel()}


def spaces_box() -> type:
    """gymnasium's Box (imported late)."""
    from gymnasium import spaces

    return spaces.Box


def evaluate(ctx: RunContext, policy: Any, *, episodes: int, deterministic: bool) -> None:
    """Play ``episodes`` recorded games (game k from env seed ``seed + EVAL_SEED_OFFSET + k``); each closes its team
    row (or per-agent rows) with its δ."""
    ctx.count_agent_steps()  # the same step unit as training (a stored run's eval child too)
    env = ctx.make_env(slot=0)
    team = bool(getattr(ctx, "team", False))
    for k in range(episodes):
        if ctx.should_stop():  # in an evaluation mode: Ctrl-C only
            break
        game = play_game(policy, env, seed=ctx.seed + EVAL_SEED_OFFSET + k, deterministic=deterministic)
        names = [TEAM] if team else list(env.possible_agents)
        per_agent = game["td"].reshape(game["length"], -1)
        for j, agent in enumerate(names):
            ctx.td(game["td"] if team else per_agent[:, j], agent=agent, slot=0)
            ctx.end_episode(agent=agent, slot=0)


#: Plays one unrecorded game: (model, env, seed=, deterministic=) → {"return", "length", "success", ...}.
PlayFn = Callable[..., dict[str, Any]]


def scores(
    policy: Any, env: Any, *, games: int, seed: int, deterministic: bool, play: PlayFn | None = None
) -> dict[str, float]:
    """Mean return, mean length and success rate of ``games`` unrecorded games of the periodic evaluation: game k
    from env seed ``seed + PERIODIC_EVAL_SEED_OFFSET + k`` (not the final evaluation's games)."""
    play = play or play_game
    played = [play(policy, env, seed=seed + PERIODIC_EVAL_SEED_OFFSET + k, deterministic=deterministic)
              for k in range(games)]  # fmt: skip
    succ = [g["success"] for g in played if g["success"] is not None]
    return {
        "return": float(np.mean([g["return"] for g in played])),
        "length": float(np.mean([g["length"] for g in played])),
        "success": float(np.mean(succ)) if succ else float("nan"),
    }


# ---------------------------------------------------------------------------------------------
# Periodic evaluation and the best checkpoint
# ---------------------------------------------------------------------------------------------
@contextmanager
def isolated_rngs(model: Any) -> Iterator[None]:
    """Leave training's random streams as they were (numpy's global RNG, torch's CPU RNG, the model's
    action-space sampler), so that a run with periodic evaluation trains exactly as one without."""
    import copy

    import torch as th

    np_state = np.random.get_state()
    space = getattr(model, "action_space", None)
    sampler = getattr(space, "_np_random", None)
    saved = copy.deepcopy(sampler) if sampler is not None else None
    with th.random.fork_rng(devices=[]):
        try:
            yield
        finally:
            np.random.set_state(np_state)
            if space is not None:
                space._np_random = saved


def periodic_modes(params: Params) -> list[str]:
    """The modes each periodic evaluation plays: ``eval_modes`` (``both``: deterministic, stochastic), and the
    ``best_by`` mode if it is not among them."""
    modes = str(getattr(params, "eval_modes", "stochastic"))
    out = ["deterministic", "stochastic"] if modes == "both" else [modes]
    best_by = str(getattr(params, "best_by", "stochastic"))
    return out if best_by in out else [*out, best_by]


class Evaluator:
    """Evaluates every ``eval_freq`` steps; keeps ``best.zip`` by the ``best_by`` mode's mean return (on the periodic
    evaluation's own games, see :data:`PERIODIC_EVAL_SEED_OFFSET`).

    ``play`` plays one unrecorded game (a parallel env's shared-policy game by default; the single-agent
    plugins pass their own episode player).
    """

    def __init__(self, ctx: RunContext, params: Params, play: PlayFn | None = None) -> None:
        self.ctx = ctx
        self.play = play or play_game
        self.freq = int(getattr(params, "eval_freq", 0))
        self.games = int(getattr(params, "eval_games", 5))
        self.best_by = str(getattr(params, "best_by", "stochastic"))
        self.modes = periodic_modes(params)
        self.best = -np.inf
        self.best_step: int | None = None
        self.last_step: int | None = None
        self._env: Any = None

    def __call__(self, model: Any, step: int) -> None:
        """Play the evaluation games at ``step``; save ``best.zip`` on a new best score."""
        if self.freq <= 0 or step == self.last_step:
            return
        if self._env is None:
            self._env = self.ctx.make_raw_env()  # type: ignore[attr-defined]
        self.last_step = step
        score = None
        for mode in self.modes:
            det = mode == "deterministic"
            with isolated_rngs(model):
                s = scores(model, self._env, games=self.games, seed=self.ctx.seed, deterministic=det, play=self.play)
            for key, value in s.items():
                if np.isfinite(value):
                    self.ctx.metric(f"eval/{mode}_{key}", value, step)
            if mode == self.best_by:
                score = s["return"]
        if score is not None and score > self.best:
            self.best, self.best_step = score, step
            model.save(self.ctx.artifact_path("best.zip"))
            data = {"name": "best", "step": step, "score": score, "by": self.best_by}
            self.ctx.event(EVENT_CHECKPOINT, data)

    def callback(self) -> Any:
        """An SB3 callback evaluating at the start, then after each rollout that crosses ``eval_freq``."""
        from stable_baselines3.common.callbacks import BaseCallback

        outer = self

        class PeriodicEval(BaseCallback):
            """Evaluation between rollouts, never inside one."""

            def _on_training_start(self) -> None:
                self.next_at = 0

            def _on_rollout_start(self) -> None:
                if outer.freq > 0 and self.num_timesteps >= self.next_at:
                    outer(self.model, self.num_timesteps)
                    self.next_at = self.num_timesteps + outer.freq

            def _on_step(self) -> bool:
                return True

        return PeriodicEval()

    def close(self, model: Any) -> None:
        """Evaluate the final weights; register ``best.zip``."""
        if self.freq <= 0:
            return
        self(model, int(model.num_timesteps))
        if self.best_step is not None:
            self.ctx.save_artifact("checkpoint", self.ctx.artifact_path("best.zip"), step=self.best_step)
        if self._env is not None:
            self._env.close()


def periodic_save(ctx: RunContext, params: Params) -> Any:
    """An SB3 callback saving ``step-N.zip`` checkpoints every ``save_freq`` steps, between rollouts."""
    from stable_baselines3.common.callbacks import BaseCallback

    freq = int(getattr(params, "save_freq", 0))

    class PeriodicSave(BaseCallback):
        """A checkpoint artifact at the first rollout start past each multiple of ``save_freq``."""

        def _on_training_start(self) -> None:
            self.next_at = freq

        def _on_rollout_start(self) -> None:
            if freq > 0 and self.num_timesteps >= self.next_at:
                path = ctx.artifact_path(f"step-{self.num_timesteps}.zip")
                self.model.save(path)
                ctx.save_artifact("checkpoint", path, step=self.num_timesteps)
                self.next_at = (self.num_timesteps // freq + 1) * freq

        def _on_step(self) -> bool:
            return True

    return PeriodicSave()


def note_no_update(ctx: RunContext, params: Params, model: Any, *, unit: str = "steps") -> None:
    """Say so when training ended without one gradient update (an episode budget spent inside SB3's first rollout,
    a budget within the off-policy warm-up): the final policy is the one the run started from."""
    note = ctx.note
    if getattr(model, "_n_updates", 1) or getattr(ctx, "stop_requested", False):
        return
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    b = ctx.budget
    which = "episode" if b.episodes is not None and ctx.episodes_done >= b.episodes else "step"
    lineage = getattr(ctx, "lineage", None) or {}
    start = f"run {lineage['parent_id']}'s final policy" if lineage.get("checkpoint") else "the initial policy"
    what = "checkpoint" if getattr(params, "save_checkpoint", True) else "policy"
    if what == "policy":
        start = start.replace(" policy", " one")
    if isinstance(model, OnPolicyAlgorithm):
        shape = "n_steps × n_envs" + (" × agents" if unit != "steps" else "")
        why = f"before the first rollout of {int(model.n_steps) * int(model.n_envs)} {unit} ({shape}) was complete"
        hint = "give a --steps budget, or a smaller n_steps"
    else:
        starts = int(getattr(model, "learning_starts", 0))
        why = (f"within the warm-up of learning_starts={starts} random steps" if ctx.steps_done <= starts
               else "before the first update")  # fmt: skip
        hint = "lower learning_starts, or give a larger budget"
        if ctx.steps_done > starts and getattr(model, "gradient_steps", 1) == 0:
            note(f"gradient_steps=0: the run made no update in its {ctx.steps_done} {unit}; the final {what} is "
                 f"{start} (gradient_steps=-1 makes as many as the steps collected, N > 0 that many per rollout)")
            return
    note(f"the {which} budget ({b.episodes if which == 'episode' else b.steps}) ended after {ctx.steps_done} {unit}, "
         f"{why}: no update was made; the final {what} is {start} ({hint})")


def note_budget_overrun(ctx: RunContext, params: Params, *, unit: str = "episode") -> None:
    """Say so when an episode budget was passed: the env copies step together, so several can finish an episode
    in the step that reaches the budget, and every finished one is kept (it was played, its steps are counted)."""
    note = ctx.note
    budget = ctx.budget.episodes
    done = ctx.episodes_done
    if budget is None or done <= budget:
        return
    more = done - budget
    article = "an" if unit[0] in "aeiou" else "a"
    note(f"{done} {unit}s are recorded, {more} more than the episode budget ({budget}): the "
         f"{int(getattr(params, 'n_envs', 1))} env copies (n_envs) step together, and several finished {article} "
         f"{unit} in the step that reached the budget; every finished {unit} is kept")


# ---------------------------------------------------------------------------------------------
# Fine-tuning lineage
# ---------------------------------------------------------------------------------------------
def note_stage(ctx: RunContext, model: Any, kind: str | None, *, replay: int | None = None) -> None:
    """Say what a ``--from`` stage starts from: whose weights, whether its optimiser state is kept, and for an
    off-policy algorithm whether its replay buffer was loaded (``replay``: its transitions) or its warm-up of
    ``learning_starts`` random steps comes again. A fresh stage is said by ``rltool run`` before the run starts."""
    note = ctx.note
    lineage = getattr(ctx, "lineage", None) or {}
    if kind not in ("surgical", "rebuild"):
        return
    parent = lineage.get("parent_id")
    changed = [*sorted({k for group in (lineage.get("changed") or {}).values() for k in group}),
               *_seed_and_budget_changes(ctx, parent)]  # fmt: skip
    what = f"{', '.join(changed)} changed" if changed else "no param, seed or budget changed"
    how = ("its optimiser state is kept too" if kind == "surgical"
           else "the weights only, with a new optimiser state")  # fmt: skip
    which = lineage.get("checkpoint_name") or "final"
    text = f"this run continues from run {parent}'s {which} weights, a {kind} stage ({what}): {how}"
    starts = getattr(model, "learning_starts", None)
    if starts is not None:  # off-policy
        starts = int(starts)
        if replay:
            text += f"; it trains on run {parent}'s replay buffer ({replay} transitions)"
            if starts > 0:
                text += f", and acts at random for {starts} more steps to reach learning_starts"
        elif starts > 0:
            why, hint = (("a rebuild stage does not load the parent's", "") if kind == "rebuild" else
                         (f"run {parent} saved none", f", or train run {parent} with --set save_replay_buffer=true"))
            text += (f"; its replay buffer starts empty ({why}), so its first learning_starts={starts} steps act at "
                     f"random to refill it (--set learning_starts=0 to update from the start{hint})")
    note(text)


def _budget_text(episodes: int | None, steps: int | None) -> str:
    """A budget as ``N episodes``, ``N steps`` or both."""
    parts = ([f"{episodes} episodes"] if episodes is not None else []) + ([f"{steps} steps"] if steps is not None
                                                                          else [])  # fmt: skip
    return " or ".join(parts) or "none"


def _seed_and_budget_changes(ctx: RunContext, parent: Any) -> list[str]:
    """``seed 0 → 5`` and ``budget 1024 → 512 steps`` when the stage's differ from its parent's (they are no
    params, so the lineage's ``changed`` leaves them out, and neither makes a stage rebuild)."""
    store = getattr(ctx, "store", None)
    if store is None or parent is None:
        return []
    from rltool.store import read

    try:
        row = read.run(store, int(parent))
    except Exception:  # noqa: BLE001 - the parent row is only read for the note
        return []
    out = []
    if row.get("seed") is not None and int(row["seed"]) != int(ctx.seed):
        out.append(f"seed {int(row['seed'])} → {int(ctx.seed)}")
    old = ((row.get("config") or {}).get("budget")) or {}
    b = ctx.budget
    if old and (old.get("episodes"), old.get("steps")) != (b.episodes, b.steps):
        before, after = _budget_text(old.get("episodes"), old.get("steps")), _budget_text(b.episodes, b.steps)
        unit = before.rsplit(" ", 1)[-1]
        if " or " not in before + after and after.endswith(f" {unit}"):  # budget 512 → 256 steps
            before = before[: -len(unit) - 1]
        out.append(f"budget {before} → {after}")
    return out


#: SB3's total_timesteps of a run with an episode budget (the callback stops it at the budget).
NO_STEP_BUDGET = 10**12


def note_settings(ctx: RunContext, params: Params) -> None:
    """Say what a setting will not do in this run: periodic-evaluation settings without eval_freq (the evaluation is
    off), a lin_X schedule under an episode budget (SB3 decays it over total_timesteps, which that leaves unset)."""
    import dataclasses

    fields = {f.name: f for f in dataclasses.fields(params)}
    if "eval_freq" in fields and int(getattr(params, "eval_freq", 0)) <= 0:
        idle = [k for k in ("eval_games", "eval_modes", "best_by") if k in fields
                and getattr(params, k) != fields[k].default]  # fmt: skip
        if idle:
            given = ", ".join(f"{k}={getattr(params, k)}" for k in idle)
            ctx.note(f"{given} {'does' if len(idle) == 1 else 'do'} nothing without eval_freq > 0: the periodic "
                     "evaluation is off (--set eval_freq=N evaluates every N steps; --eval-episodes and --eval-mode "
                     "set the final evaluation)")
    if ctx.budget.steps is None:
        lin = [f"{k}={getattr(params, k)}" for k, f in fields.items()
               if f.metadata.get("schedule") and isinstance(getattr(params, k), str)]  # fmt: skip
        if lin:
            ctx.note(f"{', '.join(lin)}: SB3 runs a schedule over the --steps budget, and an episode budget gives "
                     f"none ({NO_STEP_BUDGET:.0e} steps are assumed), so it stays at its start in effect; give --steps "
                     "for it to reach 0 at the run's end")


def init_from_parent(ctx: RunContext, model: Any, load: Callable[[str], Any]) -> str | None:
    """Copy the parent run's weights into ``model`` (and its optimiser state for a surgical stage)."""
    lineage = getattr(ctx, "lineage", None) or {}
    path = lineage.get("checkpoint")
    if not path:
        return None
    parent = load(path)
    model.policy.load_state_dict(parent.policy.state_dict())
    sha256 = lineage.get("checkpoint_sha256")  # verified by the runner before the run started
    if sha256 is None:
        from rltool.store.runs import sha256_of

        sha256 = sha256_of(path)
    ctx.event(EVENT_LOADED, {"param": "--from", "ref": str(lineage.get("parent_id")), "path": path,
                         "sha256": sha256, "checkpoint": lineage.get("checkpoint_name") or "final",
                         "kind": lineage.get("kind")})  # fmt: skip
    if lineage.get("kind") == "surgical":
        # One optimiser (PPO, A2C, DQN) or one per network (SAC, TD3, DDPG: actor and critic).
        for owner in ("", "actor", "critic"):
            mine = getattr(getattr(model.policy, owner, None) if owner else model.policy, "optimizer", None)
            theirs = getattr(getattr(parent.policy, owner, None) if owner else parent.policy, "optimizer", None)
            if mine is not None and theirs is not None:
                mine.load_state_dict(theirs.state_dict())
        # SAC's learned entropy coefficient lives outside the policy (kept unless ent_coef was changed).
        changed = (lineage.get("changed") or {}).get("algo", {})
        if getattr(parent, "log_ent_coef", None) is not None and getattr(model, "log_ent_coef", None) is not None \
                and "ent_coef" not in changed:  # fmt: skip
            import torch as th

            with th.no_grad():
                model.log_ent_coef.copy_(parent.log_ent_coef.to(model.log_ent_coef.device))
            model.ent_coef_optimizer.load_state_dict(parent.ent_coef_optimizer.state_dict())
        # DQN's ε goes on from the parent's last value, not from exploration_initial_eps again (unless changed).
        rate = getattr(parent, "exploration_rate", None)
        if rate is not None and hasattr(model, "exploration_schedule") \
                and not any(k.startswith("exploration_") for k in changed):  # fmt: skip
            from stable_baselines3.common.utils import ConstantSchedule

            model.exploration_schedule = ConstantSchedule(float(rate))
            model.exploration_rate = float(rate)
    return str(lineage.get("kind"))


# ---------------------------------------------------------------------------------------------
# Build and train
# ---------------------------------------------------------------------------------------------
def build(plugin: Any, ctx: RunContext, params: Params) -> Any:
    """The SB3 model on a GameVecEnv of ``n_envs`` recorded game copies."""
    n_copies = int(getattr(params, "n_envs", 1))
    copies = [ctx.make_env(slot=c) for c in range(n_copies)]
    vec = GameVecEnv(copies, team=bool(getattr(ctx, "team", False)))
    kw = plugin.sb3_kwargs(params)
    policy = plugin.resolve_policy(kw.pop("policy"), vec.observation_space)
    with warnings.catch_warnings():  # SB3 says it in its own terms (its n_envs = agents × copies): said below in ours
        warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
        model = plugin.algo_class()(policy, vec, seed=ctx.seed, verbose=0, **kw)
    record_resolved(ctx, policy, model)
    batch, n_steps = kw.get("batch_size"), kw.get("n_steps")
    if batch and n_steps and (n_steps * vec.num_envs) % batch:
        rollout = n_steps * vec.num_envs
        ctx.note(f"batch_size={batch} does not divide a rollout of n_steps × agents × copies = {n_steps} × "
                 f"{vec.num_envs // n_copies} × {n_copies} = {rollout} agent-steps, so every epoch ends on a "
                 f"mini-batch of {rollout % batch}")
    return model


def record_resolved(ctx: RunContext, policy: str, model: Any) -> None:
    """Store what the model was built with (``policy=auto`` and ``device=auto`` say it only at build time) as a
    ``resolved`` event, so that ``rltool show`` names the policy class and device a stored run trained with."""
    ctx.event(EVENT_RESOLVED, {"policy": policy, "policy_class": type(model.policy).__name__,
                               "device": str(model.device)})  # fmt: skip


def flush_metrics(model: Any) -> None:
    """SB3 writes an update's losses at the end of the next rollout, so the last update's would never be stored; the
    logger (:func:`~rltool.plugins.algos.sb3._metric_logger`) keys them by the step that update was made at."""
    model.logger.dump(step=model.num_timesteps)


def train(plugin: Any, ctx: RunContext, params: Params) -> Any:
    """Learn with TD reporting per game and periodic evaluation; save ``final`` (and ``best``)."""
    from stable_baselines3.common.callbacks import CallbackList

    from rltool.plugins.algos.sb3 import _make_callback, _metric_logger

    ctx.count_agent_steps()  # --steps is SB3's total_timesteps: agent-steps
    model = build(plugin, ctx, params)
    model.set_logger(_metric_logger(ctx, model))
    note_stage(ctx, model, init_from_parent(ctx, model, lambda path: plugin.load(ctx, params, path)))
    note_settings(ctx, params)
    vec = model.get_env()
    inner = vec.venv if hasattr(vec, "venv") else vec
    evaluator = Evaluator(ctx, params)
    callback = CallbackList([_make_callback(ctx, model, True, inner.slot_agent), evaluator.callback(),
                             periodic_save(ctx, params)])  # fmt: skip
    total = ctx.budget.steps if ctx.budget.steps is not None else NO_STEP_BUDGET
    model.learn(total_timesteps=total, callback=callback, progress_bar=False,
                log_interval=int(getattr(params, "log_interval", 1)))
    flush_metrics(model)
    note_no_update(ctx, params, model, unit="agent-steps")
    note_budget_overrun(ctx, params, unit="game")
    if getattr(params, "save_checkpoint", True):
        path = ctx.artifact_path("final.zip")
        model.save(path)
        ctx.save_artifact("checkpoint", path)
    evaluator.close(model)
    return model
