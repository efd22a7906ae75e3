"""Two robots learn to pass a ball by choosing roles (RoboCup MSL strategy learner, after Tech United's turtles).

Every ``decision_period`` seconds each robot picks one of four roles — pass, receive, move, intercept — and a
scripted controller executes it for that period at ``dt`` physics steps:

* pass: with the ball and a peer whose role is receive, turn to the peer and kick when aimed; otherwise stay.
* receive: while the peer (role pass) holds the ball or its pass is rolling, face the ball and step onto its
  line; otherwise stay in place.
* move: drive to the centre of the field.
* intercept: drive to the earliest point where the robot can meet the rolling ball (the ball itself when held).

A boundary condition overrides every role: robots closer than ``safety_distance`` drive apart until they are
``release_distance`` apart. A pass counts (reward 1 to both robots, as each one's pass counter of the source's
Algorithm 3 goes up) when the peer gains the ball within ``pass_timeout`` of the kick. An episode is ``duration``
seconds (15 decisions by default; ``duration`` must be a whole number of decision periods and a decision period a
whole number of ``dt`` steps, so that a game lasts exactly ``duration``) and ends by truncation; it is a success
with at least ``success_passes`` passes.

Kinematics in plain floats (no contacts are needed): holonomic robots with a speed, acceleration and turn-rate
limit, a point ball with rolling deceleration that bounces off the field's edges, and a ball handler that holds
the ball once it comes within ``capture_radius`` in front of a robot. The ball stays on the ground (z = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rltool.api import INFO_RULES, INFO_SUCCESS, EnvPlugin, Params, param
from rltool.errors import ParamError

AGENTS = ("turtle_2", "turtle_3")
ROLES = ("pass", "receive", "move", "intercept")
PASS, RECEIVE, MOVE, INTERCEPT = range(4)
OBS_DIM = 20
#: Normalisation of the ball's height and speed (the source's estimates from its simulator).
BALL_HEIGHT_MAX = 2.0
BALL_SPEED_MAX = 14.0
#: Seconds after a kick during which the kicker cannot catch its own ball.
KICK_COOLDOWN = 0.3
#: Distance from a robot's centre to a held ball, in m.
HOLD_OFFSET = 0.3
#: Proportional gain of the heading controllers (rad/s per rad), before the turn-rate limit.
TURN_GAIN = 8.0
#: Seconds between recomputations of an interception point.
INTERCEPT_REPLAN = 0.1


@dataclass
class PassingParams(Params):
    """Field, robots, ball and the pass rules of the two-robot passing experiment."""

    field_length: float = param(22.0, "field length along x in m (MSL field)", range=(4.0, None))
    field_width: float = param(14.0, "field width along y in m", range=(4.0, None))
    duration: float = param(15.0, "episode length T in s (truncation)", range=(0.1, None))
    decision_period: float = param(1.0, "seconds between role choices: one env step", range=(0.01, None))
    dt: float = param(0.01, "physics step in s (100 Hz, the strategy learner's rate)", range=(1e-3, 0.1))
    pass_timeout: float = param(4.0, "T_pass: the peer must gain the ball this many s after the kick",
                                range=(0.1, None))
    safety_distance: float = param(2.5, "boundary condition: robots closer than this (m) are driven apart",
                                   range=(0.0, None))
    release_distance: float = param(3.0, "the boundary condition lets go once the robots are this far apart (m)",
                                    range=(0.0, None))
    robot_speed: float = param(3.0, "maximum robot speed in m/s", range=(0.1, None))
    robot_accel: float = param(3.0, "maximum robot acceleration in m/s²", range=(0.1, None))
    turn_rate: float = param(4.0, "maximum angular velocity in rad/s", range=(0.1, None))
    kick_speed: float = param(8.0, "ball speed of a pass in m/s", range=(0.1, BALL_SPEED_MAX))
    ball_deceleration: float = param(0.5, "rolling deceleration of a free ball in m/s²", range=(0.0, None))
    restitution: float = param(0.5, "share of the ball's normal speed kept when it bounces off the field's edge",
                               range=(0.0, 1.0))
    capture_radius: float = param(0.45, "a free ball this close to a robot's centre, in front of it, is held (m)",
                                  range=(0.05, None))
    capture_angle: float = param(60.0, "half-angle in degrees of the ball handler's front sector", range=(1.0, 180.0))
    capture_speed: float = param(10.0, "fastest ball (relative to the robot, m/s) the ball handler holds",
                                 range=(0.0, None))
    aim_tolerance: float = param(5.0, "a pass is kicked once the heading is this close to the peer (degrees)",
                                 range=(0.1, 90.0))
    start_margin: float = param(1.0, "robots and ball start at least this far inside the field (m)", range=(0.0, None))
    success_passes: int = param(1, "an episode is a success with at least this many passes", range=(1, None))

    def check(self) -> None:
        """Ranges, and the boundary condition letting go farther out than it starts."""
        super().check()
        if self.release_distance < self.safety_distance:
            raise ParamError(f"release_distance={self.release_distance} must be ≥ safety_distance="
                             f"{self.safety_distance}")  # fmt: skip
        _check_whole(self.duration, "duration", self.decision_period, "decision_period", "decisions")
        _check_whole(self.decision_period, "decision_period", self.dt, "dt", "physics steps")
        if 2 * self.start_margin >= min(self.field_length, self.field_width):
            raise ParamError(f"start_margin={self.start_margin} leaves no room on a {self.field_length} × "
                             f"{self.field_width} m field; it must be < {min(self.field_length, self.field_width) / 2}")


def whole_steps(total: float, step: float) -> int | None:
    """``total / step`` when it is a whole number ≥ 1 (within 1e-9 relative), else None."""
    ratio = total / step
    n = round(ratio)
    return n if n >= 1 and math.isclose(ratio, n, rel_tol=1e-9) else None


def _check_whole(total: float, total_name: str, step: float, step_name: str, what: str) -> None:
    """Refuse a ``total`` that is not a whole number of ``step``s: a game (or a decision) would not last ``total``."""
    if whole_steps(total, step) is not None:
        return
    n = max(1, math.floor(total / step))
    near = " or ".join(f"{v:g}" for v in sorted({float(f"{n * step:.10g}"), float(f"{(n + 1) * step:.10g}")}))
    raise ParamError(f"{total_name}={total:g} s is {total / step:.10g} {what} of {step_name}={step:g} s: it must be "
                     f"a whole number of them; valid: {total_name} a multiple of {step_name} (e.g. {near}), or a "
                     f"{step_name} that divides {total:g}")


def wrap(angle: float) -> float:
    """An angle in [-π, π)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


class PassingSim:
    """The field's state and its scripted controllers; ``advance(roles)`` plays one decision period.

    Robot i's state is ``x[i], y[i], phi[i], vx[i], vy[i], w[i]``; the ball's ``bx, by, bvx, bvy``;
    ``holder`` is the robot holding the ball (-1: none). ``kicker``/``pass_t`` track a pass in flight.
    """

    def __init__(self, p: PassingParams) -> None:
        self.p = p
        self.half_l = p.field_length / 2
        self.half_w = p.field_width / 2
        self.cos_capture = math.cos(math.radians(p.capture_angle))
        self.aim = math.radians(p.aim_tolerance)
        self.set_state([(0.0, 0.0, 0.0), (5.0, 0.0, math.pi)], (2.0, 2.0))

    def set_state(self, robots: list[tuple[float, float, float]], ball: tuple[float, float],
                  *, holder: int = -1, ball_v: tuple[float, float] = (0.0, 0.0)) -> None:
        """Robots at (x, y, φ) at rest, the ball at (x, y) with velocity ``ball_v`` (held by ``holder``)."""
        self.x = [float(r[0]) for r in robots]
        self.y = [float(r[1]) for r in robots]
        self.phi = [float(r[2]) for r in robots]
        self.vx, self.vy, self.w = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        self.bx, self.by = float(ball[0]), float(ball[1])
        self.bvx, self.bvy = float(ball_v[0]), float(ball_v[1])
        self.holder = holder
        self.kicker, self.pass_t = -1, 0.0
        self.cooldown = [0.0, 0.0]
        self.apart = False
        self.targets: list[tuple[float, float] | None] = [None, None]
        self.replan = [0.0, 0.0]
        if holder >= 0:
            self._hold()

    # -- controllers ----------------------------------------------------------------------------------------
    def _face(self, i: int, tx: float, ty: float) -> float:
        """Angular velocity command turning robot i towards (tx, ty)."""
        err = wrap(math.atan2(ty - self.y[i], tx - self.x[i]) - self.phi[i])
        return max(-self.p.turn_rate, min(self.p.turn_rate, TURN_GAIN * err))

    def _drive(self, i: int, tx: float, ty: float) -> tuple[float, float]:
        """Velocity command towards (tx, ty): full speed, slowing down to stop on it."""
        dx, dy = tx - self.x[i], ty - self.y[i]
        d = math.hypot(dx, dy)
        if d < 1e-6:
            return 0.0, 0.0
        speed = min(self.p.robot_speed, math.sqrt(2 * self.p.robot_accel * d))
        return speed * dx / d, speed * dy / d

    def ball_at(self, t: float) -> tuple[float, float]:
        """Where the free ball will be after ``t`` s of rolling (no bounces), clipped to the field."""
        s = math.hypot(self.bvx, self.bvy)
        if s < 1e-9:
            return self.bx, self.by
        a = self.p.ball_deceleration
        t = min(t, s / a) if a > 0 else t
        travel = s * t - 0.5 * a * t * t
        x = self.bx + self.bvx / s * travel
        y = self.by + self.bvy / s * travel
        return max(-self.half_l, min(self.half_l, x)), max(-self.half_w, min(self.half_w, y))

    def interception_point(self, i: int) -> tuple[float, float]:
        """The earliest point on the ball's path robot i can reach in time (the ball itself when held or at rest)."""
        if self.holder >= 0 or math.hypot(self.bvx, self.bvy) < 1e-9:
            return self.bx, self.by
        reach = self.p.capture_radius
        for k in range(1, 61):
            t = 0.1 * k
            px, py = self.ball_at(t)
            if math.hypot(px - self.x[i], py - self.y[i]) - reach <= self.p.robot_speed * t:
                return px, py
        return self.ball_at(6.0)

    def command(self, i: int, role: int, peer_role: int) -> tuple[float, float, float, bool]:
        """Robot i's (vx, vy, ω) command and whether it kicks, for its ``role`` (boundary condition first)."""
        j = 1 - i
        if self.apart:
            dx, dy = self.x[i] - self.x[j], self.y[i] - self.y[j]
            d = math.hypot(dx, dy) or 1.0
            s = self.p.robot_speed
            return s * dx / d, s * dy / d, self._face(i, self.bx, self.by), False
        if role == PASS:
            if self.holder == i and peer_role == RECEIVE:
                w = self._face(i, self.x[j], self.y[j])
                err = wrap(math.atan2(self.y[j] - self.y[i], self.x[j] - self.x[i]) - self.phi[i])
                return 0.0, 0.0, w, abs(err) <= self.aim
            return 0.0, 0.0, 0.0, False
        if role == RECEIVE:
            incoming = self.kicker == j and self.holder < 0
            if (self.holder == j and peer_role == PASS) or incoming:
                vx = vy = 0.0
                s = math.hypot(self.bvx, self.bvy)
                if incoming and s > 1e-6:  # step onto the ball's line
                    ux, uy = self.bvx / s, self.bvy / s
                    along = (self.x[i] - self.bx) * ux + (self.y[i] - self.by) * uy
                    vx, vy = self._drive(i, self.bx + ux * along, self.by + uy * along)
                return vx, vy, self._face(i, self.bx, self.by), False
            return 0.0, 0.0, 0.0, False
        if role == MOVE:
            vx, vy = self._drive(i, 0.0, 0.0)
            return vx, vy, self._face(i, self.bx, self.by), False
        # intercept
        if self.holder == i:
            return 0.0, 0.0, 0.0, False
        if self.targets[i] is None or self.replan[i] <= 0.0:
            self.targets[i] = self.interception_point(i)
            self.replan[i] = INTERCEPT_REPLAN
        tx, ty = self.targets[i]  # type: ignore[misc]
        vx, vy = self._drive(i, tx, ty)
        return vx, vy, self._face(i, self.bx, self.by), False

    # -- physics --------------------------------------------------------------------------------------------
    def _hold(self) -> None:
        h = self.holder
        self.bx = self.x[h] + HOLD_OFFSET * math.cos(self.phi[h])
        self.by = self.y[h] + HOLD_OFFSET * math.sin(self.phi[h])
        self.bvx, self.bvy = self.vx[h], self.vy[h]

    def substep(self, roles: tuple[int, int], events: list[dict[str, float]]) -> int:
        """One physics step with ``roles``; adds fired rules to ``events`` (one dict per robot); returns passes."""
        p, dt = self.p, self.p.dt
        d = math.hypot(self.x[0] - self.x[1], self.y[0] - self.y[1])
        if not self.apart and d < p.safety_distance:
            self.apart = True
            for ev in events:
                ev["boundary"] = ev.get("boundary", 0.0) + 1.0
        elif self.apart and d >= p.release_distance:
            self.apart = False
        cmds = [self.command(i, roles[i], roles[1 - i]) for i in range(2)]
        dv_max = p.robot_accel * dt
        for i, (cvx, cvy, cw, _) in enumerate(cmds):
            dvx, dvy = cvx - self.vx[i], cvy - self.vy[i]
            n = math.hypot(dvx, dvy)
            if n > dv_max:
                dvx, dvy = dvx * dv_max / n, dvy * dv_max / n
            self.vx[i] += dvx
            self.vy[i] += dvy
            self.w[i] = cw
            self.x[i] += self.vx[i] * dt
            self.y[i] += self.vy[i] * dt
            self.phi[i] = wrap(self.phi[i] + cw * dt)
            if abs(self.x[i]) > self.half_l:
                self.x[i], self.vx[i] = math.copysign(self.half_l, self.x[i]), 0.0
            if abs(self.y[i]) > self.half_w:
                self.y[i], self.vy[i] = math.copysign(self.half_w, self.y[i]), 0.0
            self.cooldown[i] = max(0.0, self.cooldown[i] - dt)
            self.replan[i] -= dt
        for i, (_, _, _, kick) in enumerate(cmds):
            if kick and self.holder == i:
                self._hold()
                self.bvx = p.kick_speed * math.cos(self.phi[i]) + self.vx[i]
                self.bvy = p.kick_speed * math.sin(self.phi[i]) + self.vy[i]
                self.holder, self.kicker, self.pass_t = -1, i, 0.0
                self.cooldown[i] = KICK_COOLDOWN
                events[i]["pass_kick"] = events[i].get("pass_kick", 0.0) + 1.0
        if self.holder >= 0:
            self._hold()
            return 0
        self._roll(dt)
        return self._capture(events)

    def _roll(self, dt: float) -> None:
        s = math.hypot(self.bvx, self.bvy)
        if s > 0.0:
            slow = max(0.0, s - self.p.ball_deceleration * dt) / s
            self.bvx *= slow
            self.bvy *= slow
        self.bx += self.bvx * dt
        self.by += self.bvy * dt
        e = self.p.restitution
        if abs(self.bx) > self.half_l:
            self.bx, self.bvx = math.copysign(self.half_l, self.bx), -e * self.bvx
        if abs(self.by) > self.half_w:
            self.by, self.bvy = math.copysign(self.half_w, self.by), -e * self.bvy
        if self.kicker >= 0:
            self.pass_t += dt

    def _capture(self, events: list[dict[str, float]]) -> int:
        """A free ball in front of a robot is held; a pass counts when the kicker's peer gets it in time."""
        best, best_d = -1, math.inf
        for i in range(2):
            if self.cooldown[i] > 0.0:
                continue
            rx, ry = self.bx - self.x[i], self.by - self.y[i]
            d = math.hypot(rx, ry)
            if d > self.p.capture_radius or d >= best_d:
                continue
            front = d < 1e-9 or (rx * math.cos(self.phi[i]) + ry * math.sin(self.phi[i])) / d >= self.cos_capture
            slow = math.hypot(self.bvx - self.vx[i], self.bvy - self.vy[i]) <= self.p.capture_speed
            if front and slow:
                best, best_d = i, d
        passes = 0
        if best >= 0:
            j = 1 - best
            if self.kicker == j and self.pass_t <= self.p.pass_timeout:
                passes = 1
                events[j]["pass_given"] = events[j].get("pass_given", 0.0) + 1.0
                events[best]["pass_received"] = events[best].get("pass_received", 0.0) + 1.0
            else:
                events[best]["intercept_gain"] = events[best].get("intercept_gain", 0.0) + 1.0
            self.holder, self.kicker = best, -1
            self._hold()
        elif self.kicker >= 0 and self.pass_t > self.p.pass_timeout:
            events[self.kicker]["pass_timeout"] = events[self.kicker].get("pass_timeout", 0.0) + 1.0
            self.kicker = -1
        return passes

    def advance(self, roles: tuple[int, int]) -> tuple[int, list[dict[str, float]]]:
        """Play one decision period with ``roles``: the passes completed and each robot's fired rules."""
        events: list[dict[str, float]] = [{f"role_{ROLES[roles[0]]}": 1.0}, {f"role_{ROLES[roles[1]]}": 1.0}]
        self.targets = [None, None]
        n = whole_steps(self.p.decision_period, self.p.dt) or 1  # a whole number: PassingParams.check
        passes = 0
        for _ in range(n):
            passes += self.substep(roles, events)
        return passes, events

    def observe(self, i: int) -> np.ndarray:
        """Robot i's 20 normalised inputs: own pose and velocity, the peer's and the ball's relative ones,
        possession (self, peer)."""
        j = 1 - i
        p = self.p
        vmax, wmax = p.robot_speed, p.turn_rate
        o = [
            self.x[i] / self.half_l, self.y[i] / self.half_w, self.phi[i] / math.pi,
            self.vx[i] / vmax, self.vy[i] / vmax, self.w[i] / wmax,
            (self.x[j] - self.x[i]) / p.field_length, (self.y[j] - self.y[i]) / p.field_width,
            wrap(self.phi[j] - self.phi[i]) / math.pi,
            (self.vx[j] - self.vx[i]) / vmax, (self.vy[j] - self.vy[i]) / vmax, (self.w[j] - self.w[i]) / wmax,
            (self.bx - self.x[i]) / p.field_length, (self.by - self.y[i]) / p.field_width, 0.0 / BALL_HEIGHT_MAX,
            (self.bvx - self.vx[i]) / BALL_SPEED_MAX, (self.bvy - self.vy[i]) / BALL_SPEED_MAX, 0.0 / BALL_SPEED_MAX,
            1.0 if self.holder == i else 0.0, 1.0 if self.holder == j else 0.0,
        ]  # fmt: skip
        return np.clip(np.asarray(o, dtype=np.float32), -2.0, 2.0)


class PassingEnv:
    """PettingZoo parallel env: agents ``turtle_2`` and ``turtle_3`` each choose a role (Discrete(4)) per step."""

    metadata = {"name": "passing_v0", "render_modes": []}
    #: Names of the actions, for per-role metrics.
    action_names = ROLES

    def __init__(self, params: PassingParams, seed: int | None = None) -> None:
        from gymnasium import spaces

        self.params = params
        self.sim = PassingSim(params)
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self._obs_space = spaces.Box(-2.0, 2.0, (OBS_DIM,), dtype=np.float32)
        self._act_space = spaces.Discrete(len(ROLES))
        self.max_steps = whole_steps(params.duration, params.decision_period) or 1  # whole: PassingParams.check
        self.rng = np.random.default_rng(seed)
        self.t = 0
        self.passes = 0

    def observation_space(self, agent: str) -> Any:
        """Box(-2, 2, (20,)): the normalised state the policy network reads."""
        return self._obs_space

    def action_space(self, agent: str) -> Any:
        """Discrete(4): 0 pass, 1 receive, 2 move, 3 intercept."""
        return self._act_space

    def _obs(self) -> dict[str, np.ndarray]:
        return {a: self.sim.observe(i) for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Robots at random poses at rest, the ball at rest at a random spot on the ground."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        m = self.params.start_margin
        hl, hw = self.sim.half_l - m, self.sim.half_w - m
        u = self.rng.uniform
        robots = [(float(u(-hl, hl)), float(u(-hw, hw)), float(u(-math.pi, math.pi))) for _ in range(2)]
        self.sim.set_state(robots, (float(u(-hl, hl)), float(u(-hw, hw))))
        self.agents = list(self.possible_agents)
        self.t = 0
        self.passes = 0
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Both robots play their roles for one decision period; each gets 1 per completed pass."""
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        roles = tuple(int(actions[a]) for a in self.possible_agents)
        for a, r in zip(self.possible_agents, roles, strict=True):
            if not 0 <= r < len(ROLES):
                raise ValueError(f"{a}: role {r} is not one of 0..{len(ROLES) - 1} ({', '.join(ROLES)})")
        passes, events = self.sim.advance(roles)  # type: ignore[arg-type]
        self.t += 1
        self.passes += passes
        done = self.t >= self.max_steps
        rewards = {a: float(passes) for a in self.possible_agents}
        infos: dict[str, dict] = {a: {INFO_RULES: events[i]} for i, a in enumerate(self.possible_agents)}
        if done:
            for a in self.possible_agents:
                infos[a][INFO_SUCCESS] = self.passes >= self.params.success_passes
                infos[a]["passes"] = self.passes
        obs = self._obs()
        terms = dict.fromkeys(self.possible_agents, False)
        truncs = dict.fromkeys(self.possible_agents, done)
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def render(self) -> None:
        """No rendering."""

    def close(self) -> None:
        """Nothing to release."""


class Passing(EnvPlugin):
    """Env plugin ``passing``: two robots choose roles to pass a ball; one row per robot per game."""

    Params = PassingParams
    description = "two MSL robots pass a ball by choosing roles (pass/receive/move/intercept) each second"
    multi_agent = True

    def make(self, params: Params, *, seed: int | None = None, render_mode: str | None = None) -> Any:
        """The parallel env (``seed`` seeds its first reset when that reset gives none)."""
        assert isinstance(params, PassingParams)
        return PassingEnv(params, seed)
