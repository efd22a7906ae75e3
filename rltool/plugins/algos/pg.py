"""Policy gradients of the MSL strategy learner: ``simple-pg``, ``vpg``, and the hand-written ``rule-based`` roles.

Both learners follow OpenAI Spinning Up's formulation, as the source document does. One policy network is shared
by every agent of a game (each robot acts on its own observation; the data of both robots trains it):

* ``simple-pg`` (Algorithm 1): after ``batch_episodes`` games, one Adam step on
  ``-mean_t log π(a_t|s_t) R(τ)`` over every agent-step of the batch, ``R(τ)`` the undiscounted return of that
  agent's game. No critic, so no TD errors are reported.
* ``vpg`` (Algorithm 2): GAE(γ, λ) advantages from a value network (normalised over the batch), one Adam step on
  ``-mean_t log π(a_t|s_t) Â_t``, then ``v_iters`` Adam steps of mean-squared error towards the rewards-to-go.
  Each episode's one-step TD errors ``r_t + γ V(s_{t+1}) − V(s_t)`` (the value network that scores the batch) are
  reported to the run.

``rule-based`` is the source's Algorithm 4 for the ``passing`` env (the lowest robot id intercepts first, then
whoever holds the ball passes and the other receives). The uniform baseline is rltool's ``random``.

Training game k is played from env seed ``episode_seed(run seed, k)``, evaluation game k from ``run seed +
1,000,000 + k`` (common random numbers across runs and algorithms, sampled roles from a stream of that seed too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rltool.api import (
    EVAL_SEED_OFFSET,
    EVENT_LOADED,
    INFO_SUCCESS,
    SINGLE_AGENT,
    AlgoPlugin,
    Budget,
    Params,
    RunContext,
    Supports,
    episode_seed,
    param,
)
from rltool.context import is_parallel_env
from rltool.errors import ParamError

# Evaluation game k is played from env seed ``run seed + EVAL_SEED_OFFSET + k`` (training game k:
# ``episode_seed(run seed, k)``); an evaluation's sampled roles come from a stream seeded with the first of these.
#: The rule-based baseline's checkpoint: which rules it plays (no weights), so that ``rltool eval`` can replay them.
RULES_CHECKPOINT = {"algo": "rule-based", "rules": "algorithm-4"}


# ---------------------------------------------------------------------------------------------
# Playing games: one trajectory per agent
# ---------------------------------------------------------------------------------------------
@dataclass
class Trajectory:
    """One agent's part of one game: observations, actions, rewards, and how it ended."""

    agent: str
    obs: list[np.ndarray]
    actions: list[int]
    rewards: list[float]
    last_obs: np.ndarray | None = None
    terminated: bool = False
    success: bool | None = None

    @property
    def ret(self) -> float:
        """The undiscounted return R(τ)."""
        return float(sum(self.rewards))


def play(env: Any, act: Any, *, seed: int) -> list[Trajectory]:
    """One game of a gymnasium or PettingZoo parallel env; ``act(agents, obs_batch)`` gives the agents' actions."""
    if not is_parallel_env(env):
        obs, _ = env.reset(seed=seed)
        traj = Trajectory(SINGLE_AGENT, [], [], [])
        done = False
        while not done:
            a = int(act([SINGLE_AGENT], np.asarray(obs, dtype=np.float32)[None])[0])
            traj.obs.append(np.asarray(obs, dtype=np.float32))
            traj.actions.append(a)
            obs, r, term, trunc, info = env.step(a)
            traj.rewards.append(float(r))
            done = bool(term or trunc)
            traj.terminated = bool(term)
            traj.success = info.get(INFO_SUCCESS) if done else None
        traj.last_obs = np.asarray(obs, dtype=np.float32)
        return [traj]
    obs, _ = env.reset(seed=seed)
    trajs = {a: Trajectory(a, [], [], []) for a in env.agents}
    while env.agents:
        agents = list(env.agents)
        batch = np.stack([np.asarray(obs[a], dtype=np.float32) for a in agents])
        actions = act(agents, batch)
        for a, o, u in zip(agents, batch, actions, strict=True):
            trajs[a].obs.append(o)
            trajs[a].actions.append(int(u))
        obs, rew, terms, truncs, infos = env.step({a: int(u) for a, u in zip(agents, actions, strict=True)})
        for a in agents:
            trajs[a].rewards.append(float(rew.get(a, 0.0)))
            if terms.get(a, False) or truncs.get(a, False):
                trajs[a].terminated = bool(terms.get(a, False))
                trajs[a].last_obs = np.asarray(obs[a], dtype=np.float32)
                trajs[a].success = infos.get(a, {}).get(INFO_SUCCESS)
    for t in trajs.values():
        if t.last_obs is None:
            t.last_obs = t.obs[-1]
    return list(trajs.values())


def discount_cumsum(x: np.ndarray, discount: float) -> np.ndarray:
    """``y_t = Σ_k discount^k x_{t+k}`` (rewards-to-go, GAE)."""
    out = np.zeros(len(x), dtype=np.float64)
    acc = 0.0
    for t in range(len(x) - 1, -1, -1):
        acc = float(x[t]) + discount * acc
        out[t] = acc
    return out


# ---------------------------------------------------------------------------------------------
# Networks and the policy
# ---------------------------------------------------------------------------------------------
def mlp(sizes: list[int]) -> Any:
    """Linear layers of ``sizes`` with ReLU between them (none after the last)."""
    import torch.nn as nn

    layers: list[Any] = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class PGPolicy:
    """A softmax policy network (and a value network for VPG); sampled in training, argmax in evaluation."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: list[int], *, value: bool, seed: int) -> None:
        import torch

        torch.manual_seed(seed)
        self.obs_dim, self.n_actions, self.hidden = obs_dim, n_actions, list(hidden)
        self.pi = mlp([obs_dim, *hidden, n_actions])
        self.v = mlp([obs_dim, *hidden, 1]) if value else None
        self.rng = np.random.default_rng(seed)

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """Role probabilities per row of ``obs``."""
        import torch

        with torch.no_grad():
            logits = self.pi(torch.as_tensor(obs, dtype=torch.float32))
            return torch.softmax(logits.double(), dim=-1).numpy()

    def act(self, obs: np.ndarray, *, deterministic: bool, rng: np.random.Generator | None = None) -> np.ndarray:
        """One action per row: the most probable one, or a sample from ``rng`` (default: this policy's own stream,
        the training one)."""
        p = self.probs(obs)
        if deterministic:
            return np.argmax(p, axis=1)
        u = (self.rng if rng is None else rng).random(len(p))
        return np.minimum((np.cumsum(p, axis=1) < u[:, None]).sum(axis=1), p.shape[1] - 1)

    def values(self, obs: np.ndarray) -> np.ndarray:
        """V(s) per row (VPG)."""
        import torch

        assert self.v is not None
        with torch.no_grad():
            return self.v(torch.as_tensor(obs, dtype=torch.float32)).squeeze(-1).double().numpy()

    def state(self) -> dict[str, Any]:
        """Everything a checkpoint holds."""
        out = {"obs_dim": self.obs_dim, "n_actions": self.n_actions, "hidden": self.hidden,
               "pi": self.pi.state_dict()}  # fmt: skip
        if self.v is not None:
            out["v"] = self.v.state_dict()
        return out


def load_policy(path: str, *, seed: int) -> PGPolicy:
    """A policy from a ``final.pt`` checkpoint."""
    import torch

    data = torch.load(path, map_location="cpu", weights_only=True)
    pol = PGPolicy(int(data["obs_dim"]), int(data["n_actions"]), list(data["hidden"]), value="v" in data, seed=seed)
    pol.pi.load_state_dict(data["pi"])
    if pol.v is not None:
        pol.v.load_state_dict(data["v"])
    return pol


# ---------------------------------------------------------------------------------------------
# Updates (pure functions of a batch: what the tests compute by hand)
# ---------------------------------------------------------------------------------------------
def simple_pg_loss(policy: PGPolicy, batch: list[Trajectory]) -> Any:
    """``-mean over agent-steps of log π(a_t|s_t) R(τ)``: its gradient is Eq. 5's ĝ (negated) over the batch's
    agent-steps."""
    import torch

    obs = torch.as_tensor(np.concatenate([np.stack(t.obs) for t in batch]), dtype=torch.float32)
    acts = torch.as_tensor(np.concatenate([t.actions for t in batch]), dtype=torch.long)
    weights = torch.as_tensor(np.concatenate([[t.ret] * len(t.actions) for t in batch]), dtype=torch.float32)
    logp = torch.distributions.Categorical(logits=policy.pi(obs)).log_prob(acts)
    return -(logp * weights).mean()


def td_errors(policy: PGPolicy, traj: Trajectory, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """One-step TD errors δ_t = r_t + γ V(s_{t+1}) − V(s_t) and rewards-to-go with the last value bootstrapped at a
    time limit (0 after a termination), as Spinning Up's VPG buffer does."""
    v = policy.values(np.stack(traj.obs))
    last = 0.0 if traj.terminated else float(policy.values(traj.last_obs[None])[0])  # type: ignore[index]
    rews = np.append(np.asarray(traj.rewards, dtype=np.float64), last)
    vals = np.append(v, last)
    deltas = rews[:-1] + gamma * vals[1:] - vals[:-1]
    return deltas, discount_cumsum(rews, gamma)[:-1]


def gae(deltas: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """Generalised advantage estimates from TD errors."""
    return discount_cumsum(deltas, gamma * lam)


# ---------------------------------------------------------------------------------------------
# Params
# ---------------------------------------------------------------------------------------------
@dataclass
class SimplePGParams(Params):
    """Learning rate, network and batch of the simple policy gradient (the source's Table 1 varies the first two)."""

    lr: float = param(1e-3, "Adam learning rate of the policy network", range=(0.0, 1.0), exclusive_lo=True)
    hidden_sizes: list[int] = param([128], "hidden layer sizes (ReLU), e.g. 256,128,64")
    batch_episodes: int = param(10, "games per update (the source: 10 episodes of 15 s)", range=(1, None))
    eval_every: int = param(1, "evaluate every N updates (and before the first) on eval_games greedy games; 0: never",
                            range=(0, None))
    eval_games: int = param(5, "greedy games per periodic evaluation (the source: 5 samples of 15 s)", range=(1, None))
    eval_sampled: bool = param(True, "the periodic evaluation also plays its eval_games with sampled roles, as in "
                               "training (eval/stochastic_return)")
    torch_threads: int = param(1, "torch CPU threads (0: torch's default)", range=(0, None))

    def check(self) -> None:
        """Ranges, and layer sizes ≥ 1."""
        super().check()
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ParamError(f"hidden_sizes={self.hidden_sizes} must be one or more layer sizes ≥ 1, e.g. 256,128,64")


@dataclass
class VPGParams(SimplePGParams):
    """The simple policy gradient's parameters, plus the value network and GAE (same lr and sizes for both nets)."""

    lr: float = param(1e-3, "Adam learning rate of the policy network and of the value network", range=(0.0, 1.0),
                      exclusive_lo=True)
    gamma: float = param(0.99, "discount γ of GAE and the rewards-to-go", range=(0.0, 1.0))
    lam: float = param(0.97, "GAE λ", range=(0.0, 1.0))
    v_iters: int = param(80, "Adam steps fitting the value network per update (Spinning Up's default)",
                         range=(1, None))


# ---------------------------------------------------------------------------------------------
# Plugins
# ---------------------------------------------------------------------------------------------
class _PolicyGradient(AlgoPlugin):
    """Shared training loop: play ``batch_episodes`` games, update, evaluate, until the budget is spent."""

    supports = Supports(action_spaces=("Discrete",), single_agent=True, multi_agent=True, pixels=False)
    default_budget = Budget(episodes=300)  # the source: 30 updates of 10 games
    critic = False

    def check_spaces(self, params: Params, observation_space: Any, *, action_space: Any = None,
                     n_agents: int = 1) -> None:
        """A flat Box observation (the network is an MLP)."""
        shape = getattr(observation_space, "shape", None)
        if type(observation_space).__name__ != "Box" or shape is None or len(shape) != 1:
            raise ParamError(f"{type(self).__name__} needs a flat Box observation (an MLP input), got "
                             f"{observation_space}")  # fmt: skip

    def train(self, ctx: RunContext, params: Params) -> Any:
        """Batches of games, one update per batch (the last, partial batch too), periodic greedy evaluations."""
        import torch

        assert isinstance(params, SimplePGParams)
        if params.torch_threads > 0:
            torch.set_num_threads(params.torch_threads)
        env = ctx.make_env(slot=0)
        policy = self._policy(ctx, params, env)
        opt_pi = torch.optim.Adam(policy.pi.parameters(), lr=params.lr)
        opt_v = torch.optim.Adam(policy.v.parameters(), lr=params.lr) if policy.v is not None else None
        names = getattr(env, "action_names", None)
        evaluator = _Evaluator(ctx, params)
        evaluator(policy, 0)
        game, update = 0, 0
        while not ctx.should_stop():
            batch: list[Trajectory] = []
            extras: list[tuple[np.ndarray, np.ndarray]] = []
            while len(batch) < params.batch_episodes * _n_agents(env) and not ctx.should_stop():
                trajs = play(env, lambda _agents, obs: policy.act(obs, deterministic=False),
                             seed=episode_seed(ctx.seed, game))  # fmt: skip
                game += 1
                for t in trajs:
                    if self.critic:
                        deltas, rtg = td_errors(policy, t, params.gamma)  # type: ignore[attr-defined]
                        extras.append((deltas, rtg))
                        ctx.td(deltas, agent=t.agent)
                        ctx.end_episode(agent=t.agent)
                batch.extend(trajs)
            if not batch:
                break
            update += 1
            stats = self._update(policy, opt_pi, opt_v, batch, extras, params)
            step = ctx.steps_done
            for key, value in stats.items():
                ctx.metric(key, value, step)
            _action_metrics(ctx, batch, policy.n_actions, names, step)
            if params.eval_every and update % params.eval_every == 0:
                evaluator(policy, step)
        evaluator.close()
        path = ctx.artifact_path("final.pt")
        torch.save(policy.state(), path)
        ctx.save_artifact("checkpoint", path)
        return policy

    def _policy(self, ctx: RunContext, params: SimplePGParams, env: Any) -> PGPolicy:
        """A new policy, or the parent run's weights in a ``--from`` stage whose network is the same (stored as a
        ``loaded`` event with the file's sha256; a stage of other layer sizes stores one with ``"fresh": true``)."""
        agent = env.possible_agents[0] if is_parallel_env(env) else None
        obs_space = env.observation_space(agent) if agent is not None else env.observation_space
        act_space = env.action_space(agent) if agent is not None else env.action_space
        policy = PGPolicy(int(obs_space.shape[0]), int(act_space.n), params.hidden_sizes, value=self.critic,
                          seed=ctx.seed)  # fmt: skip
        lineage = getattr(ctx, "lineage", None) or {}
        path = lineage.get("checkpoint")
        if path:
            from rltool.store.runs import sha256_of

            parent_id = lineage.get("parent_id", ctx.parent_id)
            parent = load_policy(path, seed=ctx.seed)
            same = parent.hidden == policy.hidden and parent.obs_dim == policy.obs_dim and (parent.v is None) == (
                policy.v is None)  # fmt: skip
            if same:
                policy.pi.load_state_dict(parent.pi.state_dict())
                if policy.v is not None and parent.v is not None:
                    policy.v.load_state_dict(parent.v.state_dict())
                ctx.note(f"goes on from run {parent_id}'s final weights (a fresh Adam optimiser)")
            else:
                ctx.note(f"run {parent_id}'s final network has other layer sizes: this stage starts fresh")
            ctx.event(EVENT_LOADED, {"param": "--from", "ref": str(parent_id), "path": path, "sha256": sha256_of(path),
                                 "fresh": not same})  # fmt: skip
        return policy

    def _update(self, policy: PGPolicy, opt_pi: Any, opt_v: Any, batch: list[Trajectory],
                extras: list[tuple[np.ndarray, np.ndarray]], params: Any) -> dict[str, float]:
        raise NotImplementedError

    def load(self, ctx: RunContext, params: Params, path: str) -> Any:
        """The policy of a ``final.pt`` checkpoint."""
        return load_policy(path, seed=ctx.seed + EVAL_SEED_OFFSET)

    def evaluate(self, ctx: RunContext, params: Params, policy: Any, *, episodes: int, deterministic: bool) -> None:
        """Recorded games with the trained policy (argmax roles, or sampled from a stream of the evaluation seed, so
        ``rltool eval`` replays a run's own final evaluation); VPG closes each with its TD errors."""
        env = ctx.make_env(slot=0)
        rng = np.random.default_rng(ctx.seed + EVAL_SEED_OFFSET)
        for k in range(episodes):
            if ctx.should_stop():
                break
            trajs = play(env, lambda _a, obs: policy.act(obs, deterministic=deterministic, rng=rng),
                         seed=ctx.seed + EVAL_SEED_OFFSET + k)  # fmt: skip
            if self.critic:
                for t in trajs:
                    ctx.td(td_errors(policy, t, params.gamma)[0], agent=t.agent)  # type: ignore[attr-defined]
                    ctx.end_episode(agent=t.agent)
        env.close()


def _n_agents(env: Any) -> int:
    return len(env.possible_agents) if is_parallel_env(env) else 1


def _action_metrics(ctx: RunContext, batch: list[Trajectory], n: int, names: Any, step: int) -> None:
    """Each agent's action frequencies in the batch (``actions/AGENT/ROLE``)."""
    for agent in sorted({t.agent for t in batch}):
        acts = np.concatenate([t.actions for t in batch if t.agent == agent])
        freq = np.bincount(acts, minlength=n) / max(1, len(acts))
        for k in range(n):
            label = names[k] if names is not None and k < len(names) else str(k)
            ctx.metric(f"actions/{agent}/{label}", float(freq[k]), step)


class _Evaluator:
    """Greedy (and sampled) games on an unrecorded env every ``eval_every`` updates: ``eval/deterministic_return``
    and success (``eval/stochastic_*``); the same games and, for sampled roles, the same random stream each time."""

    def __init__(self, ctx: RunContext, params: SimplePGParams) -> None:
        self.ctx, self.params = ctx, params
        self.env: Any = None

    def __call__(self, policy: PGPolicy, step: int) -> None:
        if not self.params.eval_every:
            return
        if self.env is None:
            self.env = self.ctx.make_raw_env()
        for mode in ("deterministic", "stochastic") if self.params.eval_sampled else ("deterministic",):
            greedy, rng = mode == "deterministic", np.random.default_rng(self.ctx.seed + EVAL_SEED_OFFSET)
            returns, successes = [], []
            for k in range(self.params.eval_games):
                trajs = play(self.env, lambda _a, obs, g=greedy, r=rng: policy.act(obs, deterministic=g, rng=r),
                             seed=self.ctx.seed + EVAL_SEED_OFFSET + k)  # fmt: skip
                returns.append(float(np.mean([t.ret for t in trajs])))
                if trajs[0].success is not None:
                    successes.append(float(bool(trajs[0].success)))
            self.ctx.metric(f"eval/{mode}_return", float(np.mean(returns)), step)
            if successes:
                self.ctx.metric(f"eval/{mode}_success", float(np.mean(successes)), step)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()


class SimplePG(_PolicyGradient):
    """Simple policy gradient (Algorithm 1): the return of the whole game weights every log-probability."""

    Params = SimplePGParams
    description = "simple policy gradient (Spinning Up; shared MLP softmax policy, R(τ)-weighted log-probabilities)"
    reports_td = False

    def _update(self, policy: PGPolicy, opt_pi: Any, opt_v: Any, batch: list[Trajectory],
                extras: list[tuple[np.ndarray, np.ndarray]], params: Any) -> dict[str, float]:
        """One Adam step on the simple-PG loss."""
        loss = simple_pg_loss(policy, batch)
        opt_pi.zero_grad()
        loss.backward()
        opt_pi.step()
        return {"train/policy_loss": float(loss.item()), "train/mean_return": _mean_return(batch),
                "train/entropy": _entropy(policy, batch)}  # fmt: skip


class VPG(_PolicyGradient):
    """Vanilla policy gradient (Algorithm 2): GAE advantages from a value network fitted to rewards-to-go."""

    Params = VPGParams
    description = "vanilla policy gradient (Spinning Up; GAE-λ advantages, value network by MSE; reports TD errors)"
    reports_td = True
    critic = True

    def _update(self, policy: PGPolicy, opt_pi: Any, opt_v: Any, batch: list[Trajectory],
                extras: list[tuple[np.ndarray, np.ndarray]], params: Any) -> dict[str, float]:
        """One policy step on normalised GAE advantages, then ``v_iters`` value steps."""
        import torch

        obs = torch.as_tensor(np.concatenate([np.stack(t.obs) for t in batch]), dtype=torch.float32)
        acts = torch.as_tensor(np.concatenate([t.actions for t in batch]), dtype=torch.long)
        adv = np.concatenate([gae(d, params.gamma, params.lam) for d, _ in extras])
        rtg = torch.as_tensor(np.concatenate([r for _, r in extras]), dtype=torch.float32)
        std = adv.std()
        adv_t = torch.as_tensor((adv - adv.mean()) / (std if std > 0 else 1.0), dtype=torch.float32)
        logp = torch.distributions.Categorical(logits=policy.pi(obs)).log_prob(acts)
        loss_pi = -(logp * adv_t).mean()
        opt_pi.zero_grad()
        loss_pi.backward()
        opt_pi.step()
        assert policy.v is not None
        loss_v = torch.zeros(())
        for _ in range(params.v_iters):
            loss_v = ((policy.v(obs).squeeze(-1) - rtg) ** 2).mean()
            opt_v.zero_grad()
            loss_v.backward()
            opt_v.step()
        return {"train/policy_loss": float(loss_pi.item()), "train/value_loss": float(loss_v.item()),
                "train/mean_return": _mean_return(batch), "train/entropy": _entropy(policy, batch)}  # fmt: skip


def _mean_return(batch: list[Trajectory]) -> float:
    return float(np.mean([t.ret for t in batch]))


def _entropy(policy: PGPolicy, batch: list[Trajectory]) -> float:
    p = policy.probs(np.concatenate([np.stack(t.obs) for t in batch]))
    return float(-(p * np.log(np.clip(p, 1e-12, None))).sum(axis=1).mean())


# ---------------------------------------------------------------------------------------------
# The rule-based roles (Algorithm 4)
# ---------------------------------------------------------------------------------------------
class RuleBasedRoles:
    """Algorithm 4: until a robot has held the ball the lowest id intercepts and the other moves; then the holder
    passes, its peer receives, and with the ball free the lowest id intercepts while the other keeps its role."""

    def __init__(self, agents: list[str]) -> None:
        from rltool.plugins.envs.passing import INTERCEPT, MOVE

        self.lowest = sorted(agents, key=_robot_id)[0]
        self.first = {a: (INTERCEPT if a == self.lowest else MOVE) for a in agents}
        self.reset()

    def reset(self) -> None:
        """A new game: the ball has not been intercepted yet."""
        self.seen = False
        self.prev = dict(self.first)

    def act(self, agents: list[str], obs: np.ndarray) -> np.ndarray:
        """Each agent's role from its own possession inputs (self, peer: the last two of the passing env's 20)."""
        from rltool.plugins.envs.passing import INTERCEPT, PASS, RECEIVE

        if any(o[-2] > 0.5 or o[-1] > 0.5 for o in obs):
            self.seen = True
        out = []
        for a, o in zip(agents, obs, strict=True):
            if not self.seen:
                role = self.first[a]
            elif o[-2] > 0.5:
                role = PASS
            elif o[-1] > 0.5:
                role = RECEIVE
            elif a == self.lowest:
                role = INTERCEPT
            else:
                role = self.prev[a]
            self.prev[a] = role
            out.append(role)
        return np.asarray(out)


def _robot_id(agent: str) -> tuple[int, str]:
    """``turtle_2`` → (2, ...): agents ordered by the number in their name."""
    digits = "".join(ch for ch in agent if ch.isdigit())
    return (int(digits) if digits else math.inf, agent)  # type: ignore[return-value]


@dataclass
class RuleBasedParams(Params):
    """The hand rules have no parameters."""


class RuleBased(AlgoPlugin):
    """Algorithm 4's near-optimal hand rules on the ``passing`` env (baseline; no learning)."""

    Params = RuleBasedParams
    description = "hand-written role rules for the passing env (the source's near-optimal baseline; no learning)"
    supports = Supports(action_spaces=("Discrete",), single_agent=False, multi_agent=True, pixels=False)
    default_budget = Budget(episodes=300)

    def check_pairing(self, env_params: Params, params: Params, *, store: Any = None) -> None:
        """Only the passing env has these roles."""
        from rltool.plugins.envs.passing import PassingParams

        if not isinstance(env_params, PassingParams):
            raise ParamError("rule-based plays the passing env's roles only; use it with env 'passing'")

    def _play(self, ctx: RunContext, env: Any, games: int | None, *, evaluation: bool) -> None:
        """Games with the rules: training game k from ``episode_seed(seed, k)``, evaluation game k from
        ``seed + EVAL_SEED_OFFSET + k`` (the learners' games)."""
        rules = RuleBasedRoles(list(env.possible_agents))
        k = 0
        while not ctx.should_stop() and (games is None or k < games):
            rules.reset()
            play(env, rules.act, seed=ctx.seed + EVAL_SEED_OFFSET + k if evaluation else episode_seed(ctx.seed, k))
            k += 1

    def train(self, ctx: RunContext, params: Params) -> Any:
        """Play games with the rules until the budget is spent; save a weightless checkpoint naming the rules, so
        that ``rltool eval`` can play them on a run's evaluation games. A ``--from`` stage says that it plays the
        parent's rules (there are no weights to go on from) and stores a ``loaded`` event with the parent's file."""
        import json

        self._note_stage(ctx, params)
        self._play(ctx, ctx.make_env(slot=0), None, evaluation=False)
        path = ctx.artifact_path("final.json")
        with open(path, "w") as f:
            json.dump(RULES_CHECKPOINT, f)
        ctx.save_artifact("checkpoint", path)
        return None

    def _note_stage(self, ctx: RunContext, params: Params) -> None:
        """In a ``--from`` stage: check the parent's checkpoint names these rules, note it, store a ``loaded`` event."""
        lineage = getattr(ctx, "lineage", None) or {}
        path = lineage.get("checkpoint")
        if not path:
            return
        from rltool.store.runs import sha256_of

        self.load(ctx, params, path)
        parent_id = lineage.get("parent_id", ctx.parent_id)
        ctx.note(f"rule-based has no weights to go on from: this --from stage plays the same rules (Algorithm 4) as "
                 f"run {parent_id}")  # fmt: skip
        ctx.event(EVENT_LOADED, {"param": "--from", "ref": str(parent_id), "path": path, "sha256": sha256_of(path),
                             "rules": RULES_CHECKPOINT["rules"], "fresh": False})  # fmt: skip

    def load(self, ctx: RunContext, params: Params, path: str) -> Any:
        """The rules a ``final.json`` checkpoint names (there are no weights: the rules are the policy)."""
        import json

        with open(path) as f:
            data = json.load(f)
        if data != RULES_CHECKPOINT:
            raise ParamError(f"{path} is not a rule-based checkpoint (it holds {data!r}, not {RULES_CHECKPOINT!r})")
        return None

    def evaluate(self, ctx: RunContext, params: Params, policy: Any, *, episodes: int, deterministic: bool) -> None:
        """Play ``episodes`` games with the rules (they are deterministic in both modes)."""
        self._play(ctx, ctx.make_env(slot=0), episodes, evaluation=True)
