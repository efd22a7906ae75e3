"""What an SB3 / RL Zoo user meets: log_interval, lin_X schedules, n-step DQN, stage kinds and the notes a run gives."""

from __future__ import annotations

import pytest

from rltool.plugins.algos import sb3
from rltool.runner import RunSpec, prepare
from rltool.store import read
from rltool.store.db import open_store


def _notes(output: str) -> list[str]:
    return [" ".join(line.split()) for line in output.splitlines() if line.startswith("note:")]


def _errors(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.startswith("error:")]


def test_an_episode_unit_train_freq_is_said_to_end_with_its_rollout_not_blamed(cli, db_path) -> None:
    res = cli("run", "CartPole-v1", "dqn", "--steps", "256", "--seed", "1", "-q", "--set", 'train_freq=[4, "episode"]')
    assert res.exit_code == 0, res.output
    steps = int(read.run(open_store(str(db_path)), 1)["n_steps"])
    assert steps == 288
    assert _notes(res.output) == [
        "note: dqn learns in whole rollouts of train_freq = 4 episodes, so --steps 256 ran to the end of the rollout "
        "that reached it: 288 steps"]  # fmt: skip


def test_a2c_stores_every_update_and_log_interval_thins_it(cli, db_path) -> None:
    """A2C's n_steps=5: 80 updates in 400 steps, one train/value_loss row each (SB3's default logs every 100)."""
    assert cli("run", "CartPole-v1", "a2c", "--steps", "400", "--seed", "0", "-q").exit_code == 0
    assert cli("run", "CartPole-v1", "a2c", "--steps", "400", "--seed", "0", "-q", "--set", "log_interval=10",
               ).exit_code == 0  # fmt: skip
    store = open_store(str(db_path))
    every, tenth = (read.metrics(store, [i]) for i in (1, 2))
    loss = every[every["key"] == "train/value_loss"]
    assert sorted(loss["step"]) == list(range(5, 401, 5))
    assert (every["key"] == "rollout/ep_rew_mean").any()
    # SB3 dumps at every 10th rollout's end, before that rollout's update: updates 9, 19, ..., 79, and the last (80)
    # flushed after learn, each at the step it was made
    thinned = tenth[tenth["key"] == "train/n_updates"].sort_values("step")
    assert thinned["step"].tolist() == [*range(45, 400, 50), 400]
    assert thinned["value"].tolist() == [*(float(n) for n in range(9, 80, 10)), 80.0]


def test_lin_schedules_train_save_load_and_go_on_with_from(cli, db_path) -> None:
    res = cli("run", "CartPole-v1", "ppo", "--steps", "512", "--seed", "0", "-q", "--name", "lin", "--set",
              "n_steps=128", "--set", "batch_size=64", "--set", "n_epochs=1", "--set", "learning_rate=lin_0.001",
              "--set", "clip_range=lin_0.2", "--set", "clip_range_vf=lin_0.5")  # fmt: skip
    assert res.exit_code == 0, res.output
    store = open_store(str(db_path))
    params = read.run(store, 1)["algo_params"]
    assert (params["learning_rate"], params["clip_range"], params["clip_range_vf"]) == ("lin_0.001", "lin_0.2",
                                                                                         "lin_0.5")  # fmt: skip
    m = read.metrics(store, [1])
    lr = m[m["key"] == "train/learning_rate"].sort_values("step")
    assert lr["step"].tolist() == [128, 256, 384, 512]
    assert lr["value"].tolist() == pytest.approx([0.00075, 0.0005, 0.00025, 0.0])
    clip = m[m["key"] == "train/clip_range"].sort_values("step")
    assert clip["value"].tolist() == pytest.approx([0.15, 0.1, 0.05, 0.0])

    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import LinearSchedule

    path = read.verified_file(read.artifacts(store, 1, kind="checkpoint").iloc[-1])
    loaded = PPO.load(path)
    assert isinstance(loaded.lr_schedule.value_schedule, LinearSchedule)
    assert loaded.lr_schedule(0.5) == pytest.approx(0.0005)

    res = cli("run", "--from", "lin", "--steps", "256", "--set", "n_epochs=2", "-q")
    assert res.exit_code == 0 and _notes(res.output) == [
        "note: this run continues from run 1's final weights, a surgical stage (n_epochs, budget 512 → 256 steps "
        "changed): its optimiser state is kept too"], res.output  # fmt: skip
    assert read.run(store, 2)["algo_params"]["learning_rate"] == "lin_0.001"
    assert cli("eval", "lin", "--episodes", "1", "--mode", "deterministic").exit_code == 0


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("lin_x", "error: learning_rate='lin_x' for ppo: expected a number (e.g. 0.0003) or lin_X, a linear schedule "
                  "from X to 0 over training (e.g. lin_0.0003)"),
        ("lin_-1", "error: learning_rate='lin_-1' for ppo: its start X=-1 is out of range; it must be ≥ 0.0"),
        ("-1", "error: learning_rate=-1.0 for ppo is out of range; it must be ≥ 0.0"),
    ],
)  # fmt: skip
def test_a_bad_schedule_is_one_line_naming_what_is_valid(cli, db_path, value: str, expected: str) -> None:
    res = cli("run", "CartPole-v1", "ppo", "--steps", "64", "--set", f"learning_rate={value}")
    assert res.exit_code == 2 and _errors(res.output) == [expected], res.output
    res = cli("run", "CartPole-v1", "ppo", "--steps", "64", "--set", "clip_range_vf=lin_0")
    assert _errors(res.output) == ["error: clip_range_vf='lin_0' for ppo: its start X=0 is out of range; it must be "
                                   "> 0.0"]  # fmt: skip
    assert not db_path.exists() or read.runs(open_store(str(db_path))).empty


@pytest.mark.parametrize("algo", ["PPO", "A2C", "DQN", "SAC", "TD3", "DDPG"])
def test_every_learning_rate_takes_lin_x_and_docs_are_plain_text(algo: str) -> None:
    from stable_baselines3.common.utils import LinearSchedule

    cls = getattr(sb3, f"{algo}Plugin")
    fields = {f["name"]: f for f in cls.Params.describe()}
    assert fields["learning_rate"]["type"] == "float | lin_X"
    assert fields["policy_kwargs"]["type"] == "dict | None"
    for f in fields.values():
        assert ":ref:" not in f["doc"] and "``" not in f["doc"] and ":class:" not in f["doc"], (f["name"], f["doc"])
    assert f"See {algo.lower()} policies in SB3's docs." in fields["policy_kwargs"]["doc"]
    kw = cls().sb3_kwargs(cls.Params.from_dict({"learning_rate": "lin_0.002"}))
    assert isinstance(kw["learning_rate"], LinearSchedule) and kw["learning_rate"](0.25) == pytest.approx(0.0005)


def test_zoo_dict_text_gets_the_json_form(cli) -> None:
    res = cli("run", "CartPole-v1", "ppo", "--steps", "64", "--set", "policy_kwargs=dict(net_arch=[64,64])")
    assert res.exit_code == 2 and _errors(res.output) == [
        "error: policy_kwargs='dict(net_arch=[64,64])' for ppo: expected a JSON object, not Python's dict(...) (the "
        "Zoo's form), e.g. policy_kwargs='{\"net_arch\": [64, 64]}'"], res.output  # fmt: skip
    res = cli("run", "CartPole-v1", "dqn", "--steps", "64", "--set", "replay_buffer_kwargs=[1]")
    assert _errors(res.output) == [
        "error: replay_buffer_kwargs='[1]' for dqn: expected a JSON object, e.g. replay_buffer_kwargs='{\"key\": "
        "value}', or None"], res.output  # fmt: skip
    res = cli("run", "CartPole-v1", "ppo", "--steps", "64", "-q", "--set", 'policy_kwargs={"net_arch": [8]}')
    assert res.exit_code == 0, res.output


def test_n_step_dqn_loads_without_sb3_s_false_warning_and_notes_one_step_td(cli) -> None:
    note = ("note: dqn learns from 3-step returns (n_steps=3); the TD errors stored per episode are one-step (r + γ × "
            "the target's value of the next state), not that n-step target")  # fmt: skip
    res = cli("run", "CartPole-v1", "dqn", "--steps", "256", "--seed", "0", "--name", "n3", "-q", "--set", "n_steps=3",
              "--set", "learning_starts=100")  # fmt: skip
    assert res.exit_code == 0 and _notes(res.output) == [note], res.output
    for args in (["eval", "n3", "--episodes", "1", "--mode", "deterministic"], ["run", "--from", "n3", "-q"]):
        res = cli(*args)
        assert res.exit_code == 0, res.output
        assert "is ignored because a custom" not in res.output and note in _notes(res.output), res.output
    assert "note: this run continues from run 1's final weights, a surgical stage (no param, seed or budget " \
           "changed): its optimiser state is kept too" in " ".join(res.output.split())  # fmt: skip


def test_the_false_warning_filter_keeps_a_true_one() -> None:
    text = "`n_steps=3` is ignored because a custom `replay_buffer_class` (`NStepReplayBuffer`) was passed"

    class Plain:
        n_steps = 3
        replay_buffer = object()

    assert sb3._false_n_step_warning(text, Plain()) is False
    assert sb3._false_n_step_warning("another warning", Plain()) is False


def test_on_policy_gamma_gae_lambda_and_epochs_are_surgical_and_the_seed_change_is_named(cli) -> None:
    assert {"gamma", "gae_lambda", "n_epochs", "batch_size"} <= sb3.PPOPlugin.surgical_params
    assert {"gamma", "gae_lambda"} <= sb3.A2CPlugin.surgical_params
    assert not {"n_steps", "n_envs", "rms_prop_eps", "use_rms_prop"} & sb3.A2CPlugin.surgical_params
    ppo = ["CartPole-v1", "ppo", "--steps", "64", "--seed", "0", "-q", "--set", "n_steps=64", "--set", "batch_size=32"]
    assert cli("run", *ppo).exit_code == 0
    res = cli("run", "--from", "1", "-q", "--set", "gamma=0.9", "--set", "gae_lambda=0.8", "--set", "n_epochs=2")
    assert res.exit_code == 0 and _notes(res.output) == [
        "note: this run continues from run 1's final weights, a surgical stage (gae_lambda, gamma, n_epochs changed): "
        "its optimiser state is kept too"], res.output  # fmt: skip
    res = cli("run", "--from", "1", "-q", "--seed", "5")
    assert res.exit_code == 0 and _notes(res.output) == [
        "note: this run continues from run 1's final weights, a surgical stage (seed 0 → 5 changed): its optimiser "
        "state is kept too"], res.output  # fmt: skip
    assert cli("run", "CartPole-v1", "a2c", "--steps", "20", "--seed", "0", "-q").exit_code == 0
    res = cli("run", "--from", "4", "-q", "--set", "rms_prop_eps=1e-4")
    assert res.exit_code == 0 and _notes(res.output) == [
        "note: this run continues from run 4's final weights, a rebuild stage (rms_prop_eps changed): the weights "
        "only, with a new optimiser state"], res.output  # fmt: skip


def test_evaluation_settings_that_do_nothing_or_more_are_noted(cli, db_path) -> None:
    tiny = ["CartPole-v1", "ppo", "--steps", "64", "--seed", "0", "-q", "--set", "n_steps=64", "--set", "batch_size=32"]
    res = cli("run", *tiny, "--set", "eval_games=3", "--set", "best_by=deterministic")
    assert res.exit_code == 0 and _notes(res.output) == [
        "note: eval_games=3, best_by=deterministic do nothing without eval_freq > 0: the periodic evaluation is off "
        "(--set eval_freq=N evaluates every N steps; --eval-episodes and --eval-mode set the final evaluation)"
    ], res.output  # fmt: skip
    res = cli("run", *tiny, "--set", "eval_freq=64", "--set", "eval_games=2", "--set", "best_by=deterministic")
    assert res.exit_code == 0 and _notes(res.output) == [
        "note: best_by=deterministic is not among eval_modes=stochastic, so each periodic evaluation also plays 2 "
        "deterministic games to pick the best checkpoint (stored as eval/deterministic_* metrics)"], res.output
    keys = set(read.metrics(open_store(str(db_path)), [2])["key"])
    assert {"eval/deterministic_return", "eval/stochastic_return"} <= keys


def test_rollout_notes_name_agents_only_for_a_shared_policy(cli, store) -> None:
    from rltool.cli.run import start_notes

    res = cli("run", "CartPole-v1", "ppo", "--steps", "300", "--seed", "0", "-q", "--set", "n_steps=256",
              "--set", "n_epochs=1")  # fmt: skip
    assert res.exit_code == 0 and _notes(res.output) == [
        "note: ppo learns in whole rollouts of n_steps × n_envs = 256 steps, so --steps 300 runs to the end of a "
        "rollout"], res.output  # fmt: skip
    spec = RunSpec(env="pistonball", algo="ppo", steps=1500, seed=0, overrides={"n_pistons": "4", "n_steps": "256"})
    prepared = prepare(store, spec)
    assert prepared.algo_plugin.rollout_steps(prepared.algo_params) == 1024
    assert start_notes(prepared, algo="ppo", eval_modes=set()) == [
        "ppo learns in whole rollouts of n_steps × agents × n_envs = 256 × 4 × 1 = 1024 agent-steps, so --steps 1500 "
        "runs to the end of a rollout"]  # fmt: skip
