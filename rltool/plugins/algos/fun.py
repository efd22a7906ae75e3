"""Algo plugin ``fun``: FeUdal Networks (Vezhnevets et al. 2017) as "Feudal Networks for Hierarchical
Reinforcement Learning Revisited" (Augenstein, 2019) describes and tests them.

Worker: an LSTM over the shared perception z_t (the full state, eq. 4-1) gives U_t (|A| × k); the policy is
softmax(U_t w_t) (eq. 3-12), w_t = φ(Σ_{i=t-c}^{t} g_i) with φ linear without bias. Manager: s_t = f^Mspace(z_t),
a dilated LSTM (r cores, one updated per step, outputs pooled over the last r steps; the FuN paper pools over c,
the same at the defaults c = r = 10) gives the goal g_t (unit norm), trained by the transition policy gradient
A^M_t ∇ d_cos(s_{t+c} − s_t, g_t) (eq. 3-14). The Worker's reward is r_t + α r^I_t (eq. 3-34), r^I_t the mean of
d_cos(s_t − s_{t−i}, g_{t−i}) over i = 1..c; both are trained with the vanilla policy gradient the thesis uses (GAE
advantages, a critic per level), at settings for a small budget rather than Spinning Up's (one Adam, lr 0.01, an
update every 4 episodes: docs/FUN.md).

``manager``: ``learned`` (the full FuN; ``init_from`` starts its Manager from another run's), ``trained`` (a fixed
Manager: another run's, frozen, with ``init_from``; without it the thesis's stub, g_t = +1 along the cart
position and |w_t| = stub_w), ``random`` (a Manager network initialised from the run's seed and frozen: the
control of a frozen transferred one) or ``untrained`` (the thesis's baseline: g_t as the stub's, w_t of magnitude
stub_epsilon in a random direction). ``horizon`` c defaults to the FuN paper's 10 (c = r); the thesis's stub runs
use 200, its episode length.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from rltool.api import (
    EVAL_SEED_OFFSET,
    EVENT_LOADED,
    AlgoPlugin,
    Budget,
    Params,
    RunContext,
    Supports,
    episode_seed,
    param,
)
from rltool.errors import ParamError, UsageError

#: What a checkpoint file of this plugin holds besides the weights (and refuses to load without).
FORMAT = "rltool-fun-1"
#: Model sizes a transferred Manager must share with the run that loads it.
_MANAGER_KEYS = ("obs_dim", "goal_dim", "dilation")


@dataclass
class FuNParams(Params):
    """Architecture, Manager mode and the policy-gradient settings of a FuN run."""

    manager: str = param(
        "learned",
        "learned: Manager trained by the transition policy gradient | trained: a fixed Manager (init_from's, "
        "frozen; else the thesis's stub goal) | random: a Manager network initialised from the seed, frozen | "
        "untrained: the thesis's baseline (w_t of magnitude stub_epsilon)",
        choices=("learned", "trained", "random", "untrained"),
    )
    init_from: str = param("", "start the Manager from this run's final checkpoint (run id, name or a .pt path)")
    horizon: int = param(10, "c: the goal horizon in steps (the FuN paper's c = r = 10; the thesis's stub runs use "
                         "200, its episode length)", range=(1, None))  # fmt: skip
    alpha: float = param(1.0, "α: weight of the intrinsic reward (the thesis: 1)", range=(0.0, None))
    hidden: int = param(32, "units of the Worker LSTM", range=(1, None))
    embed_dim: int = param(8, "k: size of the goal embedding w_t", range=(1, None))
    goal_dim: int = param(8, "d: size of the Manager's state space s_t and goal g_t", range=(1, None))
    dilation: int = param(10, "r: cores of the Manager's dilated LSTM", range=(1, None))
    goal_axis: int = param(0, "observation index the stub goal points along (0: cart position)", range=(0, None))
    stub_w: float = param(1.0, "|w_t| of the trained-Manager stub (the thesis's Table 2: 1)", range=(0.0, None))
    stub_epsilon: float = param(1e-5, "|w_t| of the untrained Manager (the thesis's Table 1: 1e-5)",
                                range=(0.0, None))  # fmt: skip
    gamma: float = param(0.99, "discount of the Worker", range=(0.0, 1.0))
    manager_gamma: float = param(0.99, "discount of the Manager", range=(0.0, 1.0))
    lam: float = param(0.97, "GAE λ of the Worker's advantages (Spinning Up VPG's default)", range=(0.0, 1.0))
    lr: float = param(0.01, "Adam learning rate", range=(0.0, 1.0), exclusive_lo=True)
    batch_episodes: int = param(4, "episodes per policy-gradient update", range=(1, None))
    train_iters: int = param(1, "gradient steps per update (VPG: 1)", range=(1, None))
    vf_coef: float = param(0.5, "weight of the critics' squared error", range=(0.0, None))
    entropy_coef: float = param(0.0, "weight of the Worker's entropy bonus", range=(0.0, None))
    max_grad_norm: float = param(1.0, "gradient norm clip (0: none)", range=(0.0, None))
    torch_threads: int = param(1, "torch CPU threads (0: torch's default)", range=(0, None))

    def check(self) -> None:
        """Refuse a non-default value of a param the Manager mode does not use (it would be silently ignored)."""
        super().check()
        unused = _unused_params(self.manager, bool(self.init_from))
        defaults = type(self)()
        wrong = [k for k in unused if getattr(self, k) != getattr(defaults, k)]
        if wrong:
            mode = f"manager={self.manager}" + (f" with init_from={self.init_from!r}" if self.init_from else
                                                (" (the stub)" if self.manager == "trained" else ""))
            given = ", ".join(f"{k}={getattr(self, k)!r}" for k in wrong)
            raise ParamError(f"{given}: {mode} does not use {', '.join(wrong)} (it ignores {', '.join(unused)}); "
                             "drop it or choose the manager mode that uses it")  # fmt: skip


def _unused_params(manager: str, init_from: bool) -> tuple[str, ...]:
    """The params a Manager mode ignores: the stub's with a Manager network, the network's with the stub, and the
    Manager's discount wherever no Manager learns."""
    if manager == "learned":
        return ("goal_axis", "stub_w", "stub_epsilon")
    if manager == "random" or manager == "trained" and init_from:
        return ("goal_axis", "stub_w", "stub_epsilon", "manager_gamma")
    if manager == "trained":
        return ("goal_dim", "dilation", "stub_epsilon", "manager_gamma")
    return ("goal_dim", "dilation", "stub_w", "manager_gamma")


# ---------------------------------------------------------------------------------------------------------
# Pure parts: cosine similarity and the intrinsic reward
# ---------------------------------------------------------------------------------------------------------
def d_cos(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cosine similarity along the last axis (eq. 3-32); 0 where either vector is zero."""
    na = np.linalg.norm(a, axis=-1)
    nb = np.linalg.norm(b, axis=-1)
    dot = np.sum(a * b, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where((na > 0) & (nb > 0), dot / np.maximum(na * nb, 1e-300), 0.0)
    return out


def intrinsic_reward(s: np.ndarray, g: np.ndarray, t: int, c: int) -> float:
    """r^I_t = mean over i = 1..min(c, t) of d_cos(s_t − s_{t−i}, g_{t−i}): how far the state moved in the
    directions of the recent goals (``s``, ``g``: one row per step, at least t + 1); 0 at t = 0."""
    n = min(c, t)
    if n <= 0:
        return 0.0
    past = slice(t - n, t)
    return float(np.mean(d_cos(s[t][None, :] - s[past], g[past])))


# ---------------------------------------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------------------------------------
def _torch() -> Any:
    import torch

    return torch


def build_model(cfg: Mapping[str, Any]) -> Any:
    """The FuN module for sizes ``cfg`` (obs_dim, n_actions, hidden, embed_dim, goal_dim, dilation)."""
    torch = _torch()
    nn = torch.nn

    class DilatedLSTM(nn.Module):
        """r LSTM cores sharing weights; step t updates core t mod r; the output is the mean of the last r."""

        def __init__(self, size: int, r: int) -> None:
            super().__init__()
            self.lstm = nn.LSTM(size, size, batch_first=True)
            self.r = r

        def forward(self, x: Any) -> Any:
            b, t, d = x.shape
            r = self.r
            n = -(-t // r)
            xp = torch.nn.functional.pad(x, (0, 0, 0, n * r - t))
            grouped = xp.reshape(b, n, r, d).transpose(1, 2).reshape(b * r, n, d)
            h, _ = self.lstm(grouped)
            h = h.reshape(b, r, n, d).transpose(1, 2).reshape(b, n * r, d)[:, :t]
            csum = torch.cumsum(h, dim=1)
            before = torch.cat([torch.zeros_like(csum[:, :r]), csum[:, :-r]], dim=1)[:, :t]
            count = torch.clamp(torch.arange(1, t + 1, dtype=x.dtype), max=r).reshape(1, t, 1)
            return (csum - before) / count

        def start(self) -> dict[str, Any]:
            d = self.lstm.hidden_size
            zeros = [torch.zeros(1, 1, d) for _ in range(2 * self.r)]
            return {"h": zeros[: self.r], "c": zeros[self.r :], "t": 0, "out": deque(maxlen=self.r)}

        def step(self, x: Any, st: dict[str, Any]) -> Any:
            j = st["t"] % self.r
            out, (h, c) = self.lstm(x.reshape(1, 1, -1), (st["h"][j], st["c"][j]))
            st["h"][j], st["c"][j] = h, c
            st["t"] += 1
            st["out"].append(out.reshape(-1))
            return torch.stack(list(st["out"])).mean(0)

    def critic() -> Any:
        """A value MLP on the perception z_t (kept off the recurrent features the policies use)."""
        return nn.Sequential(nn.Linear(cfg["obs_dim"], 64), nn.Tanh(), nn.Linear(64, 1))

    class FuN(nn.Module):
        """Worker (LSTM → U_t) and Manager (f^Mspace → dilated LSTM → g_t), a critic each; φ without bias."""

        def __init__(self) -> None:
            super().__init__()
            self.cfg = dict(cfg)
            o, a, k, d = cfg["obs_dim"], cfg["n_actions"], cfg["embed_dim"], cfg["goal_dim"]
            self.mspace = nn.Sequential(nn.Linear(o, d), nn.ReLU())
            self.mrnn = DilatedLSTM(d, cfg["dilation"])
            self.mcritic = critic()
            self.wrnn = nn.LSTM(o, cfg["hidden"], batch_first=True)
            self.u = nn.Linear(cfg["hidden"], a * k)
            self.wcritic = critic()
            self.phi = nn.Linear(d, k, bias=False)

        def critics(self) -> list[Any]:
            """The critics' parameters (clipped apart: their squared errors dwarf the policy gradients)."""
            return [*self.mcritic.parameters(), *self.wcritic.parameters()]

        def manager_modules(self) -> list[Any]:
            """What a transferred Manager consists of."""
            return [self.mspace, self.mrnn, self.mcritic]

    return FuN()


def _unit(x: Any) -> Any:
    return x / (x.norm(dim=-1, keepdim=True) + 1e-8)


class Agent:
    """A FuN model plus the Manager mode: sequence forward (updates) and step forward (acting) that agree."""

    def __init__(self, model: Any, params: FuNParams, *, w_fixed: np.ndarray | None, frozen: bool) -> None:
        self.torch = _torch()
        self.model = model
        self.c = params.horizon
        self.axis = params.goal_axis
        #: None: goals from the Manager network; else the stub's fixed w_t (g_t = +1 along ``axis``).
        self.w_fixed = None if w_fixed is None else self.torch.tensor(w_fixed, dtype=self.torch.float32)
        self.frozen = frozen
        self.n_actions = model.cfg["n_actions"]
        self.k = model.cfg["embed_dim"]

    @property
    def stub(self) -> bool:
        """Whether the Manager is the thesis's hand-set stub (no network)."""
        return self.w_fixed is not None

    def learns_manager(self) -> bool:
        """Whether the transition policy gradient trains the Manager network."""
        return not self.stub and not self.frozen

    # -- sequences --------------------------------------------------------------------------------------
    def forward(self, obs: Any) -> dict[str, Any]:
        """For observations [B, T, obs_dim]: logits [B, T, A], Worker/Manager values [B, T], s and g [B, T, ·]."""
        torch, m = self.torch, self.model
        h, _ = m.wrnn(obs)
        b, t, _ = obs.shape
        u = m.u(h).reshape(b, t, self.n_actions, self.k)
        vw = m.wcritic(obs).squeeze(-1)
        if self.stub:
            s = obs[..., self.axis : self.axis + 1]
            g = torch.ones_like(s)
            w = self.w_fixed.expand(b, t, self.k)
            vm = torch.zeros_like(vw)
        else:
            with torch.set_grad_enabled(torch.is_grad_enabled() and not self.frozen):
                s = m.mspace(obs)
                gh = m.mrnn(s)
                g = _unit(gh)
                vm = m.mcritic(obs).squeeze(-1)
            csum = torch.cumsum(g.detach(), dim=1)  # no gradient from the Worker into the Manager
            c = self.c + 1
            before = torch.cat([torch.zeros_like(csum[:, :c]), csum[:, :-c]], dim=1)[:, :t] if t > c else 0.0
            w = m.phi(csum - before)
        logits = torch.einsum("btak,btk->bta", u, w)
        return {"logits": logits, "vw": vw, "vm": vm, "s": s, "g": g}

    # -- steps ------------------------------------------------------------------------------------------
    def start(self) -> dict[str, Any]:
        """Recurrent state at an episode's start."""
        st: dict[str, Any] = {"w": None, "goals": deque(maxlen=self.c + 1)}
        if not self.stub:
            st["m"] = self.model.mrnn.start()
        return st

    def step(self, obs: np.ndarray, st: dict[str, Any]) -> dict[str, Any]:
        """One step of :meth:`forward` (no gradient): logits, values, s_t and g_t as numpy/float."""
        torch, m = self.torch, self.model
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32)).reshape(1, 1, -1)
        h, st["w"] = m.wrnn(x, st["w"])
        u = m.u(h).reshape(self.n_actions, self.k)
        vw = float(m.wcritic(x))
        if self.stub:
            s = x.reshape(-1)[self.axis : self.axis + 1]
            g = torch.ones_like(s)
            w = self.w_fixed
            vm = 0.0
        else:
            s = m.mspace(x).reshape(-1)
            gh = m.mrnn.step(s, st["m"])
            g = _unit(gh)
            vm = float(m.mcritic(x))
            st["goals"].append(g)
            w = m.phi(torch.stack(list(st["goals"])).sum(0))
        logits = u @ w
        return {"logits": logits.numpy(), "vw": vw, "vm": vm, "s": s.numpy().copy(), "g": g.numpy().copy()}


def policy_from_logits(logits: np.ndarray) -> np.ndarray:
    """softmax(U_t w_t) (eq. 3-10)."""
    z = logits - np.max(logits)
    p = np.exp(z)
    return p / p.sum()


# ---------------------------------------------------------------------------------------------------------
# Advantages
# ---------------------------------------------------------------------------------------------------------
def gae(rewards: np.ndarray, values: np.ndarray, last: float, gamma: float, lam: float) -> np.ndarray:
    """GAE(λ) advantages of one episode; ``values`` per step, ``last`` the value after it (0 when terminated)."""
    v_next = np.append(values[1:], last)
    delta = rewards + gamma * v_next - values
    adv = np.zeros_like(delta)
    acc = 0.0
    for i in range(len(delta) - 1, -1, -1):
        acc = delta[i] + gamma * lam * acc
        adv[i] = acc
    return adv


def discounted(rewards: np.ndarray, last: float, gamma: float) -> np.ndarray:
    """Rewards-to-go of one episode, bootstrapped with ``last``."""
    out = np.zeros_like(rewards)
    acc = last
    for i in range(len(rewards) - 1, -1, -1):
        acc = rewards[i] + gamma * acc
        out[i] = acc
    return out


class _Rows:
    """A growing array of per-step vectors (``rows``: the filled part), so each step's reward needs no copy."""

    def __init__(self, first: np.ndarray) -> None:
        self.buf = np.zeros((256, len(first)))
        self.buf[0] = first
        self.n = 1

    def append(self, row: np.ndarray) -> None:
        if self.n == len(self.buf):
            self.buf = np.concatenate([self.buf, np.zeros_like(self.buf)])
        self.buf[self.n] = row
        self.n += 1

    @property
    def rows(self) -> np.ndarray:
        return self.buf[: self.n]


@dataclass
class Episode:
    """One played episode: T actions, T + 1 observations (the last for bootstrapping)."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    intrinsic: np.ndarray
    terminated: bool


# ---------------------------------------------------------------------------------------------------------
# Checkpoints and init_from
# ---------------------------------------------------------------------------------------------------------
def save_checkpoint(path: str, agent: Agent, params: FuNParams, *, manager_learned: bool) -> None:
    """Weights, sizes, the Manager mode and the stub's w_t in one torch file."""
    torch = _torch()
    torch.save({"format": FORMAT, "cfg": dict(agent.model.cfg), "state": agent.model.state_dict(),
                "manager": params.manager, "manager_learned": manager_learned,
                "w_fixed": None if agent.w_fixed is None else agent.w_fixed.tolist()}, path)  # fmt: skip


def read_checkpoint(path: str) -> dict[str, Any]:
    """A checkpoint written by :func:`save_checkpoint`; ParamError for any other file."""
    torch = _torch()
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user error
        raise ParamError(f"'{path}' is not a FuN checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ParamError(f"'{path}' is not a FuN checkpoint (no '{FORMAT}' format mark)")
    return data


def resolve_checkpoint(store: Any, ref: str) -> tuple[str, int | None]:
    """The final checkpoint of run ``ref`` (id, name or ``latest``) and its id; ``(ref, None)`` for a file."""
    if ref.endswith(".pt") or os.path.isfile(ref):
        if not os.path.isfile(ref):
            raise ParamError(f"init_from={ref!r}: no such file")
        return ref, None
    if store is None:
        raise ParamError(f"init_from={ref!r}: no database to look the run up in; give a .pt path")
    from rltool.store import read

    try:
        run_id = read.resolve_run(store, ref)
        rows = read.artifacts(store, run_id, kind="checkpoint")
        rows = rows[[read.checkpoint_name(p) == "final" for p in rows["path"]]] if not rows.empty else rows
        if rows.empty:
            row = read.run(store, run_id)
            raise ParamError(f"init_from={ref!r}: run {run_id} ({row['algo']}, {row['status']}) kept no final "
                             "checkpoint")  # fmt: skip
        return read.verified_file(rows.iloc[-1]), run_id
    except UsageError as exc:
        if isinstance(exc, ParamError):
            raise
        raise ParamError(f"init_from={ref!r}: {exc}") from None


def check_manager_source(data: Mapping[str, Any], ref: str, cfg: Mapping[str, Any]) -> None:
    """Refuse a source whose Manager was never trained or has other sizes than this run's."""
    if not data.get("manager_learned"):
        raise ParamError(f"init_from={ref!r}: that run's Manager was never trained (manager={data.get('manager')}); "
                         "give a run with manager=learned")  # fmt: skip
    theirs = data["cfg"]
    for key in _MANAGER_KEYS:
        if theirs.get(key) != cfg.get(key):
            raise ParamError(f"init_from={ref!r}: its Manager has {key}={theirs.get(key)}, this run "
                             f"{key}={cfg.get(key)}; set {key}={theirs.get(key)}")  # fmt: skip


def _check_source_file(path: str, ref: str, params: FuNParams) -> None:
    """:func:`check_manager_source` of the checkpoint file at ``path`` against this run's sizes."""
    data = read_checkpoint(path)
    check_manager_source(data, ref, {**data["cfg"], **_sizes(params)})


def _recorded_source(ctx: RunContext) -> dict[str, Any] | None:
    """What init_from resolved to when this run started (its config's ``sources``: run id or file, sha256)."""
    store, run_id = getattr(ctx, "store", None), getattr(ctx, "run_id", None)
    if store is None or run_id is None:
        return None
    from rltool.store import read

    try:
        config = dict(read.run(store, run_id)["config"] or {})
    except UsageError:
        return None
    source = (config.get("sources") or {}).get("init_from")
    return dict(source) if source else None


def _stage_gives(lineage: Mapping[str, Any], key: str) -> bool:
    """Whether a ``--from`` stage's own settings give algo param ``key`` (else it inherits its parent's)."""
    if "given" in lineage:
        return key in {str(k).removeprefix("algo.") for k in lineage["given"] or ()}
    return key in ((lineage.get("changed") or {}).get("algo") or {})


def _inherited_source(store: Any, lineage: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The init_from source a ``--from`` stage that does not give init_from keeps: the one its parent recorded
    (run id or file, sha256), so a name taken by a newer run since does not switch the Manager; None otherwise."""
    if not lineage or store is None or _stage_gives(lineage, "init_from"):
        return None
    from rltool.store import read

    parent = read.run(store, int(lineage["parent_id"]))
    source = ((parent["config"] or {}).get("sources") or {}).get("init_from")
    return dict(source) if source else None


def _source_path(store: Any, ref: str, source: Mapping[str, Any] | None) -> str:
    """The checkpoint init_from loads: the recorded source's (its file unchanged) or, with none, ``ref`` resolved."""
    if source is None:
        return resolve_checkpoint(store, ref)[0]
    from rltool.store.runs import sha256_of

    if source.get("run") is not None:
        try:
            path, _ = resolve_checkpoint(store, str(source["run"]))
        except ParamError as exc:  # say the name the stage inherits, and that the run is the one recorded then
            why = str(exc).split(": ", 1)[-1]
            raise ParamError(f"init_from={ref!r} (run {source['run']}, the Manager source this stage's parent "
                             f"recorded): {why}; set init_from to load another Manager") from None
    else:
        path = str(source.get("file"))
        if not os.path.isfile(path):
            raise ParamError(f"init_from={ref!r}: the recorded file '{path}' is missing")
    if source.get("sha256") and sha256_of(path) != source["sha256"]:
        raise ParamError(f"init_from={ref!r}: '{path}' changed since it was recorded (sha256 differs); set "
                         "init_from to load it as it is now")  # fmt: skip
    return path


# ---------------------------------------------------------------------------------------------------------
# The plugin
# ---------------------------------------------------------------------------------------------------------
class FuNPolicy:
    """A trained agent for :meth:`FuN.evaluate` and ``rltool eval``."""

    def __init__(self, agent: Agent) -> None:
        self.agent = agent


class FuN(AlgoPlugin):
    """Algo plugin ``fun``: Manager-Worker FuN trained by the vanilla policy gradient; TD errors of the Worker's
    critic per step."""

    Params = FuNParams
    description = ("FeUdal Networks (Manager/Worker, dilated LSTM, intrinsic reward); manager "
                   "learned/trained/random/untrained")
    supports = Supports(action_spaces=("Discrete",), single_agent=True, multi_agent=False, pixels=False)
    reports_td = True
    default_budget = Budget(episodes=500)

    # -- checks before the run --------------------------------------------------------------------------
    def check_pairing(
        self, env_params: Params, params: Params, *, store: Any = None, lineage: Mapping[str, Any] | None = None
    ) -> None:
        """``init_from`` only with a Manager network that loads one (learned/trained), naming a FuN run whose
        Manager learned (a ``--from`` stage that inherits it loads the source its parent recorded: checked in
        :meth:`sources`)."""
        assert isinstance(params, FuNParams)
        if params.init_from and params.manager == "untrained":
            raise ParamError(f"init_from={params.init_from!r} with manager=untrained: the untrained Manager loads "
                             "nothing; use manager=trained (frozen) or manager=learned (fine-tuned)")  # fmt: skip
        if params.init_from and params.manager == "random":
            raise ParamError(f"init_from={params.init_from!r} with manager=random: the random Manager is initialised "
                             "from the run's seed and loads nothing; use manager=trained (frozen) or manager=learned "
                             "(fine-tuned)")  # fmt: skip
        if params.init_from and _inherited_source(store, lineage) is None \
                and (store is not None or params.init_from.endswith(".pt")):
            path, _ = resolve_checkpoint(store, params.init_from)  # there at all (before a new store file is kept)
            if store is None:  # a file: checked here; a run: in sources(), which knows whether a stage inherits it
                _check_source_file(path, params.init_from, params)

    def check_spaces(
        self, params: Params, observation_space: Any, *, action_space: Any = None, n_agents: int = 1
    ) -> None:
        """A flat Box observation with the stub's goal axis in it."""
        assert isinstance(params, FuNParams)
        shape = getattr(observation_space, "shape", None)
        if shape is None or len(shape) != 1:
            raise ParamError(f"fun needs a flat Box observation; this env's is {observation_space}")
        if params.manager in ("trained", "untrained") and not params.init_from and params.goal_axis >= shape[0]:
            raise ParamError(f"goal_axis={params.goal_axis} is out of range for an observation of {shape[0]} values")

    def sources(
        self, env_params: Params, params: Params, *, store: Any = None, lineage: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """The run (or file) and sha256 init_from resolved to; a ``--from`` stage that does not give init_from
        keeps its parent's (checked to be there, unchanged and of this stage's sizes)."""
        ref = str(getattr(params, "init_from", "") or "")
        if not ref or (store is None and not ref.endswith(".pt")):
            return {}
        from rltool.store.runs import sha256_of

        inherited = _inherited_source(store, lineage)
        assert isinstance(params, FuNParams)
        if inherited is not None:
            _check_source_file(_source_path(store, ref, inherited), ref, params)
            return {"init_from": inherited}
        path, run_id = resolve_checkpoint(store, ref)
        _check_source_file(path, ref, params)
        out: dict[str, Any] = {"run": run_id} if run_id is not None else {"file": path}
        out["sha256"] = sha256_of(path)
        return {"init_from": out}

    # -- building ---------------------------------------------------------------------------------------
    def build(self, ctx: RunContext, params: FuNParams, env: Any) -> Agent:
        """The agent for ``env``: fresh (seeded; ``random`` freezes its Manager as initialised), or with a Manager
        loaded from ``init_from``; the stub's w_t seeded."""
        torch = _torch()
        if params.torch_threads > 0:
            torch.set_num_threads(params.torch_threads)
        torch.manual_seed(ctx.seed)
        cfg = {"obs_dim": int(env.observation_space.shape[0]), "n_actions": int(env.action_space.n),
               **_sizes(params)}  # fmt: skip
        model = build_model(cfg)
        w_fixed = None
        frozen = False
        if params.init_from:
            path = _source_path(getattr(ctx, "store", None), params.init_from, _recorded_source(ctx))
            data = read_checkpoint(path)
            check_manager_source(data, params.init_from, cfg)
            state = {k: v for k, v in data["state"].items() if k.split(".")[0] in ("mspace", "mrnn", "mcritic")}
            model.load_state_dict(state, strict=False)
            frozen = params.manager == "trained"
            from rltool.store.runs import sha256_of

            ctx.event(EVENT_LOADED, {"param": "init_from", "ref": params.init_from, "path": path,
                                 "sha256": sha256_of(path), "frozen": frozen})  # fmt: skip
        elif params.manager == "random":
            frozen = True  # the Manager network as torch.manual_seed(seed) initialised it: never updated
        elif params.manager != "learned":
            rng = np.random.default_rng(ctx.seed)
            if params.manager == "trained":
                direction = np.ones(params.embed_dim) / math.sqrt(params.embed_dim)
                w_fixed = params.stub_w * direction
            else:
                direction = rng.normal(size=params.embed_dim)
                w_fixed = params.stub_epsilon * direction / np.linalg.norm(direction)
        if frozen:
            for module in model.manager_modules():
                module.requires_grad_(False)
        return Agent(model, params, w_fixed=w_fixed, frozen=frozen)

    # -- playing ----------------------------------------------------------------------------------------
    def play(
        self, ctx: RunContext, env: Any, agent: Agent, params: FuNParams, seed: int, gen: Any, *, greedy: bool
    ) -> Episode | None:
        """One episode; TD errors of the Worker's critic reported per step; None when stopped inside it."""
        torch = agent.torch
        obs, _ = env.reset(seed=seed)
        st = agent.start()
        with torch.inference_mode():
            out = agent.step(obs, st)
            obs_l, acts, rews, intr = [np.asarray(obs, dtype=np.float32)], [], [], []
            s_buf, g_buf = _Rows(out["s"]), _Rows(out["g"])
            terminated = False
            while True:
                probs = policy_from_logits(out["logits"])
                if greedy:
                    a = int(np.argmax(probs))
                else:
                    a = int(torch.multinomial(torch.as_tensor(probs), 1, generator=gen))
                obs, r, terminated, truncated, _ = env.step(a)
                v_prev = out["vw"]
                out = agent.step(obs, st)
                s_buf.append(out["s"])
                g_buf.append(out["g"])
                r_i = intrinsic_reward(s_buf.rows, g_buf.rows, s_buf.n - 1, agent.c)
                v_next = 0.0 if terminated else out["vw"]
                ctx.td(float(r) + params.alpha * r_i + params.gamma * v_next - v_prev)
                obs_l.append(np.asarray(obs, dtype=np.float32))
                acts.append(a)
                rews.append(float(r))
                intr.append(r_i)
                if terminated or truncated:
                    break
                if ctx.should_stop():
                    return None
        ctx.end_episode(intrinsic=float(np.mean(intr)), intrinsic_sum=float(np.sum(intr)))
        return Episode(np.asarray(obs_l), np.asarray(acts), np.asarray(rews), np.asarray(intr), bool(terminated))

    # -- learning ---------------------------------------------------------------------------------------
    def update(self, agent: Agent, opt: Any, params: FuNParams, batch: list[Episode]) -> dict[str, float]:
        """Vanilla policy gradient on the Worker (reward r + α r^I) and the transition policy gradient on the
        Manager (eq. 3-14), with squared-error critics; returns the losses."""
        torch = agent.torch
        n = len(batch)
        t_max = max(len(e.actions) for e in batch)
        obs = np.zeros((n, t_max + 1, batch[0].obs.shape[1]), dtype=np.float32)
        for i, e in enumerate(batch):
            obs[i, : len(e.obs)] = e.obs
        obs_t = torch.as_tensor(obs)
        stats: dict[str, float] = {}
        for _ in range(params.train_iters):
            out = agent.forward(obs_t)
            vw = out["vw"].detach().numpy()
            vm = out["vm"].detach().numpy()
            s = out["s"].detach().numpy()
            idx_b, idx_t, acts, adv_w, ret_w, adv_m, ret_m, delta_s = [], [], [], [], [], [], [], []
            for i, e in enumerate(batch):
                t = len(e.actions)
                last_w = 0.0 if e.terminated else float(vw[i, t])
                last_m = 0.0 if e.terminated else float(vm[i, t])
                a = gae(e.rewards + params.alpha * e.intrinsic, vw[i, :t], last_w, params.gamma, params.lam)
                adv_w.append(a)
                ret_w.append(a + vw[i, :t])
                rm = discounted(e.rewards, last_m, params.manager_gamma)
                ret_m.append(rm)
                adv_m.append(rm - vm[i, :t])
                ahead = np.minimum(np.arange(t) + agent.c, t)
                delta_s.append(s[i, ahead] - s[i, :t])
                idx_b.append(np.full(t, i))
                idx_t.append(np.arange(t))
                acts.append(e.actions)
            ib = torch.as_tensor(np.concatenate(idx_b))
            it = torch.as_tensor(np.concatenate(idx_t))
            act = torch.as_tensor(np.concatenate(acts))
            aw = np.concatenate(adv_w)
            aw = (aw - aw.mean()) / (aw.std() + 1e-8)
            logp_all = torch.log_softmax(out["logits"][ib, it], dim=-1)
            logp = logp_all.gather(1, act.reshape(-1, 1)).squeeze(1)
            entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
            pi_loss = -(logp * torch.as_tensor(aw, dtype=torch.float32)).mean()
            v_loss = ((out["vw"][ib, it] - torch.as_tensor(np.concatenate(ret_w), dtype=torch.float32)) ** 2).mean()
            loss = pi_loss + params.vf_coef * v_loss - params.entropy_coef * entropy
            stats.update({"train/policy_loss": pi_loss.item(), "train/value_loss": v_loss.item(),
                          "train/entropy": entropy.item()})  # fmt: skip
            if agent.learns_manager():
                am = np.concatenate(adv_m)
                am = (am - am.mean()) / (am.std() + 1e-8)
                ds = torch.as_tensor(np.concatenate(delta_s), dtype=torch.float32)
                g = out["g"][ib, it]
                cos = (ds * g).sum(-1) / (ds.norm(dim=-1) * g.norm(dim=-1) + 1e-8)
                m_loss = -(torch.as_tensor(am, dtype=torch.float32) * cos).mean()
                vm_loss = ((out["vm"][ib, it] - torch.as_tensor(np.concatenate(ret_m), dtype=torch.float32)) ** 2)
                loss = loss + m_loss + params.vf_coef * vm_loss.mean()
                stats.update({"train/manager_loss": m_loss.item(), "train/manager_value_loss": vm_loss.mean().item(),
                              "train/manager_cos": cos.mean().item()})  # fmt: skip
            opt.zero_grad()
            loss.backward()
            if params.max_grad_norm > 0:
                critics = {id(p) for p in agent.model.critics()}
                actors = [p for p in agent.model.parameters() if id(p) not in critics]
                torch.nn.utils.clip_grad_norm_(actors, params.max_grad_norm)
                torch.nn.utils.clip_grad_norm_(agent.model.critics(), params.max_grad_norm)
            opt.step()
        return stats

    # -- the plugin contract ----------------------------------------------------------------------------
    def train(self, ctx: RunContext, params: Params) -> FuNPolicy:
        """Play and update every ``batch_episodes`` episodes until the budget is spent; save ``final.pt``."""
        assert isinstance(params, FuNParams)
        torch = _torch()
        env = ctx.make_env(slot=0)
        agent = self.build(ctx, params, env)
        lineage = getattr(ctx, "lineage", None) or {}
        if lineage.get("checkpoint"):
            manager = _manager_text(params, agent, _recorded_source(ctx), kept=not _stage_gives(lineage, "init_from"))
            ctx.note(f"fun does not continue a parent's weights: this --from stage starts a new Worker, with {manager}")
        trainable = [p for p in agent.model.parameters() if p.requires_grad]
        opt = torch.optim.Adam(trainable, lr=params.lr)
        gen = torch.Generator().manual_seed(ctx.seed)
        batch: list[Episode] = []
        k = updates = 0
        while not ctx.should_stop():
            ep = self.play(ctx, env, agent, params, episode_seed(ctx.seed, k), gen, greedy=False)
            k += 1
            if ep is not None:
                batch.append(ep)
            if batch and (len(batch) >= params.batch_episodes or ep is None or ctx.should_stop()):
                # the budget's last, partial batch is learned from too (an episode cut by the budget is left out)
                for key, value in self.update(agent, opt, params, batch).items():
                    ctx.metric(key, value, ctx.steps_done)
                updates += 1
                batch = []
            if ep is None:
                break
        env.close()
        if updates == 0:
            ctx.note(f"the budget ended before the first update ({params.batch_episodes} episodes): nothing learned")
        path = ctx.artifact_path("final.pt")
        # a frozen Manager counts as trained only when it was loaded from a source that trained it (not ``random``)
        save_checkpoint(path, agent, params, manager_learned=agent.learns_manager() and updates > 0
                        or (agent.frozen and bool(params.init_from)))  # fmt: skip
        ctx.save_artifact("checkpoint", path)
        return FuNPolicy(agent)

    def evaluate(self, ctx: RunContext, params: Params, policy: Any, *, episodes: int, deterministic: bool) -> None:
        """Play ``episodes`` episodes without learning (deterministic: the most probable action)."""
        assert isinstance(params, FuNParams)
        env = ctx.make_env(slot=0)
        gen = _torch().Generator().manual_seed(ctx.seed + 1)
        for i in range(episodes):
            if ctx.should_stop():
                break
            self.play(ctx, env, policy.agent, params, ctx.seed + EVAL_SEED_OFFSET + i, gen, greedy=deterministic)
        env.close()

    def load(self, ctx: RunContext, params: Params, path: str) -> FuNPolicy:
        """A checkpoint saved by :meth:`train`."""
        assert isinstance(params, FuNParams)
        data = read_checkpoint(path)
        model = build_model(data["cfg"])
        model.load_state_dict(data["state"])
        w = data.get("w_fixed")
        frozen = data.get("manager") in ("trained", "random") and w is None
        return FuNPolicy(Agent(model, params, w_fixed=None if w is None else np.asarray(w), frozen=frozen))


def _manager_text(params: FuNParams, agent: Agent, source: Mapping[str, Any] | None, *, kept: bool) -> str:
    """What Manager a ``--from`` stage starts with, for its note (``kept``: init_from inherited, not given)."""
    if params.init_from:
        where = (f"run {source['run']}" if source and source.get("run") is not None
                 else f"'{source['file']}'" if source else repr(params.init_from))  # fmt: skip
        how = "frozen" if agent.frozen else "fine-tuned"
        whose = "its parent's init_from, the run or file the parent recorded" if kept else "this stage's init_from"
        return f"the Manager of {where} ({whose}: init_from={params.init_from!r}), {how}"
    if params.manager == "learned":
        return "a new Manager (set init_from to start from a run's Manager)"
    if params.manager == "random":
        return "a new random Manager, frozen (initialised from this stage's seed)"
    if params.manager == "trained":
        return f"the stub Manager (g_t = +1 along observation {params.goal_axis}, |w_t| = {params.stub_w})"
    return f"the untrained Manager (|w_t| = {params.stub_epsilon})"


def _sizes(params: FuNParams) -> dict[str, int]:
    """The model sizes ``params`` give."""
    return {"hidden": params.hidden, "embed_dim": params.embed_dim, "goal_dim": params.goal_dim,
            "dilation": params.dilation}  # fmt: skip
