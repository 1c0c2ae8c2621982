"""The training loop, run folders, checkpoints, resume, evaluation and the CLI around them."""

import csv
import dataclasses
import json
import math

import pytest
import torch

from mad3pg.buffers import Transitions
from mad3pg.cli import main
from mad3pg.env.tracking import TrackingEnv
from mad3pg.evaluation import evaluate_policy, random_policy
from mad3pg.training import RunFolderError, TrainConfig, evaluate_run, load_policy, train
from mad3pg.training.config import config_from_options
from mad3pg.training.records import compact_run
from mad3pg.training.schedule import OffPolicy, updates_due

TINY = dict(
    episodes=40,
    num_envs=10,
    batch_size=64,
    learning_starts=500,
    buffer_size=3000,
    update_every=20,
    eval_every=20,
    eval_episodes=8,
    final_eval_episodes=16,
    checkpoint_every=20,
    snapshot_every=20,
)


def tiny(**options) -> TrainConfig:
    return config_from_options({**TINY, **options})


def rows(path, drop=("wall_seconds",)):
    with open(path, newline="") as file:
        table = list(csv.DictReader(file))
    return [{k: v for k, v in row.items() if k not in drop} for row in table]


def test_the_off_policy_schedule_worked_by_hand():
    """One update at each multiple of update_every from learning_starts on, all those owed
    after a step taken (25 transitions a step, one update per 5), and the n-step returns of
    an episode's last steps flushed into the replay at its end."""
    assert [updates_due(t, 500, 20) for t in (499, 500, 519, 520, 1000)] == [0, 1, 1, 2, 26]
    assert [updates_due(t, 510, 20) for t in (510, 519, 520)] == [0, 0, 1]
    config = tiny(episodes=50, num_envs=25, update_every=5, learning_starts=75, episode_length=10,
                  n_step=3, buffer_size=1000, batch_size=8)  # fmt: skip
    env = config.task.make_env(25, "cpu")

    class Counting:  # the learner's place: counts its updates
        updates = 0

        def update(self, batch):
            self.updates += 1
            return {}

    learner = Counting()
    schedule = OffPolicy(config, env, learner, torch.Generator().manual_seed(0))
    obs = env.reset(seed=0)
    schedule.start(obs)
    done = []
    for step in range(1, 11):
        actions = torch.zeros(25, env.num_agents, 2)
        next_obs, rewards, terminated, truncated, info = env.step(actions)
        schedule.collect(Transitions(obs, actions, rewards, next_obs, terminated, truncated), info)
        list(schedule.due(25 * step, learner.updates))
        done.append(learner.updates)
        obs = next_obs
    assert done == [0, 0, 1, 6, 11, 16, 21, 26, 31, 36]  # the first at transition 75
    assert len(schedule.buffer) == 25 * 8  # the last 2 steps wait for the episode's end
    list(schedule.finish())
    assert len(schedule.buffer) == 25 * 10


def test_run_folder_layout_and_metrics(tmp_path):
    run = train(tiny(), tmp_path / "run", progress=False)
    assert {p.name for p in run.iterdir()} >= {
        "config.json",
        "metrics.csv",
        "evaluations.csv",
        "checkpoint.pt",
        "eval.json",
        "policies",
    }
    metrics = rows(run / "metrics.csv", drop=())
    assert [int(r["episode"]) for r in metrics] == list(range(1, 41))
    assert list(metrics[0]) == [
        "episode",
        "transitions",
        "updates",
        "reward_mean",
        "reward_agent_0",
        "reward_agent_1",
        "reward_agent_2",
        "distance_mean",
        "wall_seconds",
    ]
    # 10 copies × 100 steps per round; updates every 20 transitions from the 500th on
    assert [int(metrics[i]["transitions"]) for i in (0, 10, 39)] == [1000, 2000, 4000]
    assert int(metrics[0]["updates"]) == 1000 // 20 - 499 // 20
    assert int(metrics[-1]["updates"]) == 4000 // 20 - 499 // 20
    first = metrics[0]
    per_agent = [float(first[f"reward_agent_{i}"]) for i in range(3)]
    assert float(first["reward_mean"]) == pytest.approx(sum(per_agent) / 3, rel=1e-5)
    assert [int(r["episode"]) for r in rows(run / "evaluations.csv")] == [20, 40]
    assert sorted(p.name for p in (run / "policies").iterdir()) == [
        "episode_000020.pt",
        "episode_000040.pt",
    ]
    result = json.loads((run / "eval.json").read_text())
    for key in ("tracking_reward", "episode_reward_mean", "episode_reward_var"):
        assert isinstance(result[key], float)
    assert result["episodes"] == 16 and len(result["per_agent"]) == 3
    assert result["tracking_reward"] == pytest.approx(
        sum(a["tracking_reward"] for a in result["per_agent"]) / 3, rel=1e-5
    )
    assert TrainConfig.load(run / "config.json").to_dict() == tiny().to_dict()


def test_same_seed_same_metrics_and_another_seed_differs(tmp_path):
    a = train(tiny(), tmp_path / "a", progress=False)
    b = train(tiny(), tmp_path / "b", progress=False)
    c = train(tiny(seed=1), tmp_path / "c", progress=False)
    assert rows(a / "metrics.csv") == rows(b / "metrics.csv")
    assert rows(a / "metrics.csv") != rows(c / "metrics.csv")
    assert rows(a / "evaluations.csv") == rows(b / "evaluations.csv")


def test_resume_after_a_stop_gives_the_uninterrupted_run(tmp_path):
    whole = train(tiny(), tmp_path / "whole", progress=False)
    # killed after 30 episodes: its last checkpoint is at 20, rows 21-30 were written after it
    part = train(tiny(), tmp_path / "part", progress=False, stop_after_episodes=30)
    assert len(rows(part / "metrics.csv")) == 30 and not (part / "eval.json").exists()
    with pytest.raises(RunFolderError, match="--resume"):
        train(tiny(), part, progress=False)
    train(None, part, resume=True, progress=False)
    assert rows(part / "metrics.csv") == rows(whole / "metrics.csv")
    assert rows(part / "evaluations.csv") == rows(whole / "evaluations.csv")
    done = json.loads((part / "eval.json").read_text())
    expected = json.loads((whole / "eval.json").read_text())
    assert done["tracking_reward"] == expected["tracking_reward"]
    assert done["per_agent"] == expected["per_agent"]


def test_checkpoint_reload_gives_identical_actions(tmp_path):
    run = train(tiny(episodes=20, snapshot_every=0), tmp_path / "run", progress=False)
    state = torch.load(run / "checkpoint.pt")
    policy = load_policy(run)
    assert torch.equal(policy.learner.actor.params.detach(), state["learner"]["actor"])
    obs = TrackingEnv("paper-n3", num_envs=5).reset(seed=3)
    again = load_policy(run)
    assert torch.equal(policy(obs), again(obs))
    assert policy(obs).shape == (5, 3, 2)


def test_finished_runs_are_not_overwritten(tmp_path):
    run = train(tiny(episodes=20), tmp_path / "run", progress=False)
    before = (run / "metrics.csv").read_text()
    with pytest.raises(RunFolderError, match="--overwrite"):
        train(tiny(episodes=20), run, progress=False)
    assert (run / "metrics.csv").read_text() == before
    with pytest.raises(RunFolderError, match="nothing to resume"):
        train(None, run, resume=True, progress=False)
    train(tiny(episodes=20, seed=4), run, overwrite=True, progress=False)
    assert (run / "metrics.csv").read_text() != before


def test_evaluate_run_reproduces_and_protects_eval_json(tmp_path):
    run = train(tiny(episodes=20), tmp_path / "run", progress=False)
    written = json.loads((run / "eval.json").read_text())
    result, path = evaluate_run(run)  # same episodes and seed: the same numbers again
    assert path == run / "eval.json" and result["tracking_reward"] == written["tracking_reward"]
    with pytest.raises(RunFolderError, match="--overwrite"):
        evaluate_run(run, episodes=5)
    result, path = evaluate_run(run, episodes=5, seed=7, out=tmp_path / "other.json")
    assert json.loads(path.read_text())["episodes"] == 5
    # a snapshot file alone is read with its run's config
    (snapshot,) = (run / "policies").glob("episode_*.pt")
    result, _ = evaluate_run(snapshot, out=tmp_path / "snapshot.json")
    assert result["episode_rewards"] == written["episode_rewards"]
    # a compact record's actor.pt, evaluated on the machine that trained it, gives eval.json's
    # numbers to the bit (a record from another CPU differs in the 4th digit: issue 25 §3)
    compact_run(run)
    result, _ = evaluate_run(run / "actor.pt", out=tmp_path / "actor.json")
    assert result["episode_rewards"] == written["episode_rewards"]


def test_bad_config_values_name_the_option():
    with pytest.raises(ValueError, match="multiple of num_envs"):
        tiny(episodes=45)
    with pytest.raises(ValueError, match="unknown option 'learning_rate'"):
        config_from_options({"learning_rate": 0.1})
    with pytest.raises(ValueError, match="algo"):
        tiny(algo="ppo2")
    with pytest.raises(ValueError, match="continuous"):
        tiny(actions="discrete")


def test_cli_train_evaluate_and_errors(tmp_path, capsys):
    out = tmp_path / "cli"
    args = [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
    code = main(["train", "--algo", "ddpg", "--reward", "shared", "--out", str(out), *args])
    assert code == 0 and "tracking reward" in capsys.readouterr().out
    config = TrainConfig.load(out / "config.json")
    assert (
        config.algo == "ddpg" and config.env.reward == "shared" and config.learner.batch_size == 64
    )
    assert main(["train", "--out", str(out), *args]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["train", "--resume", "--out", str(out), "--seed", "3"]) == 2
    assert "drop --seed" in capsys.readouterr().err
    assert main(["evaluate", str(out), "--episodes", "4", "--out", str(tmp_path / "e.json")]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["episodes"] == 4
    assert main(["train", "--topology", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "unknown topology" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("algo", ["mad3pg", "maddpg", "ddpg"])
def test_every_critic_view_trains_on_n5(tmp_path, algo):
    run = train(
        tiny(algo=algo, topology="paper-n5-a1", episodes=20), tmp_path / algo, progress=False
    )
    assert len(json.loads((run / "eval.json").read_text())["per_agent"]) == 5


@pytest.mark.slow
def test_learning_beats_random_and_untrained_policies(tmp_path):
    """A reduced task (one tracker after a slow straight-moving target, 25-step episodes) on a
    faster schedule (an update per 5 transitions, batch 128, lr 1e-3): the paper's schedule
    needs most of its 25,000 episodes, far beyond a CI budget."""
    task = dict(topology="chain-1", target="linear", target_speed=0.2, episode_length=25)
    quiet = dict(eval_every=0, snapshot_every=0, checkpoint_every=0, final_eval_episodes=200)
    schedule = dict(update_every=5, batch_size=128, learning_starts=2000)
    lr = dict(lr_actor=1e-3, lr_critic=1e-3)
    config = config_from_options(
        {**task, **quiet, **schedule, **lr, "episodes": 1000, "num_envs": 20}
    )
    trained = train(config, tmp_path / "trained", progress=False)
    untrained_config = config_from_options({**task, **quiet, "episodes": 20, "num_envs": 20})
    untrained = train(untrained_config, tmp_path / "untrained", progress=False)
    assert json.loads((untrained / "eval.json").read_text())["policy_episode"] == 20
    random_reward = evaluate_policy(
        random_policy(torch.Generator().manual_seed(0)),
        config.graph,
        config.env,
        200,
        config.eval_seed,
    )["tracking_reward"]
    untrained_reward = json.loads((untrained / "eval.json").read_text())["tracking_reward"]
    reward = json.loads((trained / "eval.json").read_text())["tracking_reward"]
    # rewards are negative: the learner must cut the random and untrained policies' loss 4×
    # (measured with seed 0: -0.024 against -0.178 for the random policy)
    assert reward > 0.25 * random_reward, (reward, random_reward)
    assert reward > 0.25 * untrained_reward, (reward, untrained_reward)


def paper_n3_private_rewards(pos: torch.Tensor) -> torch.Tensor:
    """Eq. (9) on paper-n3 (0 ← T, 1 ← 0, 2 ← 1, unit weights, k = m = 0.1) by hand.
    pos [..., 4, 2] (trackers 0-2, then the target) -> [..., 3]"""

    def sq(a, b):
        return (pos[..., a, :] - pos[..., b, :]).square().sum(dim=-1)

    return torch.stack([-0.1 * sq(0, 3), -0.1 * sq(1, 0), -0.1 * sq(2, 1)], dim=-1)


SCHEME_LEARNERS = {
    "mad3pg": dict(batch_size=32, learning_starts=200, buffer_size=2000, update_every=50),
    "dqn": dict(batch_size=32, learning_starts=200, buffer_size=2000, update_every=50),
    "ppo": dict(epochs=1, minibatches=2),
}


@pytest.mark.parametrize("algo", list(SCHEME_LEARNERS))
@pytest.mark.parametrize("scheme", ["shared", "private"])
def test_reward_scheme_reaches_the_learner_while_metrics_and_evaluation_stay_private(
    tmp_path, monkeypatch, algo, scheme
):
    """Eq. (9) Dec-POMDP: the learner (replay buffer, or PPO's rollouts) gets the team mean of
    the private rewards in every agent's slot; metrics.csv, evaluations.csv and eval.json keep
    each agent's private reward (SPEC §4). Every reward is recomputed by hand from the
    positions of the transitions the learner was given."""
    from mad3pg.algorithms.ppo import PPO
    from mad3pg.buffers import ReplayBuffer

    steps, copies = 50, 10
    config = config_from_options(
        {
            "algo": algo,
            "reward": scheme,
            "episode_length": steps,
            "episodes": 20,
            "num_envs": copies,
            "eval_every": 10,
            "eval_episodes": 4,
            "final_eval_episodes": 4,
            "snapshot_every": 10,
            "checkpoint_every": 0,
            **SCHEME_LEARNERS[algo],
        }
    )
    learned = []  # per round: (rewards [T, E, N], next positions [T, E, N+1, 2])
    sampled = []  # rewards of the replay samples handed to update()
    if algo == "ppo":
        learn = PPO.learn

        def spy_learn(self, rollout, generator):
            own = rollout.next_obs[..., :2]  # [T, E, N, 2]: p_i, eq. (8)'s X_i
            target = own[..., 0, :] + rollout.next_obs[..., 0, 4:6]  # p_0 + β_0·(p_T − p_0)
            learned.append((rollout.rewards.clone(), torch.cat([own, target[..., None, :]], -2)))
            return learn(self, rollout, generator)

        monkeypatch.setattr(PPO, "learn", spy_learn)
    else:
        add, sample, added = ReplayBuffer.add, ReplayBuffer.sample, []

        def spy_add(self, batch):
            added.append((batch.rewards.clone(), batch.next_obs[..., :2].clone()))  # states
            return add(self, batch)

        def spy_sample(self, batch_size, generator):
            batch = sample(self, batch_size, generator)
            sampled.append(batch.rewards.clone())
            return batch

        monkeypatch.setattr(ReplayBuffer, "add", spy_add)
        monkeypatch.setattr(ReplayBuffer, "sample", spy_sample)
    run = train(config, tmp_path / "run", progress=False)
    if algo != "ppo":
        learned = [
            tuple(torch.stack(field) for field in zip(*added[r * steps : (r + 1) * steps]))
            for r in range(len(added) // steps)
        ]
        assert sampled and all((s == s[:, :1]).all() for s in sampled) == (scheme == "shared")
    assert len(learned) == 2  # two rounds of 10 episodes
    metrics = rows(run / "metrics.csv")
    for r, (rewards, pos) in enumerate(learned):
        private = paper_n3_private_rewards(pos.double())  # [T, E, 3]
        expected = private.mean(dim=-1, keepdim=True).expand_as(private)
        if scheme == "private":
            expected = private
        torch.testing.assert_close(rewards.double(), expected, rtol=1e-5, atol=1e-7)
        for e in range(copies):
            row = metrics[r * copies + e]
            per_agent = [float(row[f"reward_agent_{i}"]) for i in range(3)]
            assert per_agent == pytest.approx(private[:, e].mean(dim=0).tolist(), rel=1e-5)
            assert len(set(per_agent)) == 3  # the agents' own rewards, not the team's
    # evaluations: those of the same policies under private rewards, number for number
    private_env = dataclasses.replace(config.env, reward="private")

    def private_evaluation(episode, episodes):
        policy = load_policy(run, episode=episode)
        return evaluate_policy(policy, config.graph, private_env, episodes, config.eval_seed)

    periodic = rows(run / "evaluations.csv")
    assert [int(r["episode"]) for r in periodic] == [10, 20]
    for row in periodic:
        expected = private_evaluation(int(row["episode"]), 4)
        assert float(row["tracking_reward"]) == expected["tracking_reward"]
        assert float(row["episode_reward_var"]) == expected["episode_reward_var"]
    final = json.loads((run / "eval.json").read_text())
    expected = private_evaluation(20, 4)
    assert final["reward_scheme"] == scheme
    assert final["per_agent"] == expected["per_agent"]
    assert final["episode_rewards"] == expected["episode_rewards"]
    assert len({a["tracking_reward"] for a in final["per_agent"]}) == 3


def test_the_training_curve_scores_every_link_even_when_every_link_is_down(tmp_path):
    """metrics.csv's rewards are eq. (9) over the whole graph, as evaluations score: with every
    link down the consensus law reads zeros and stands still, so they are the rewards of
    trackers standing still from the round's starts, by hand (not the 0.0 of the up links)."""
    from mad3pg.training.seeds import round_seed

    steps, copies = 20, 2
    config = config_from_options({"algo": "consensus", "link_failure": 1.0, "episodes": copies,
                                  "num_envs": copies, "episode_length": steps,
                                  "eval_every": copies, "eval_episodes": 1,
                                  "final_eval_episodes": 1})  # fmt: skip
    run = train(config, tmp_path / "run", progress=False)
    env = TrackingEnv("paper-n3", num_envs=copies, episode_length=steps)
    env.reset(seed=round_seed(config.seed, 0))
    positions = []
    for _ in range(steps):
        env.step(torch.zeros(copies, 3, 2))
        positions.append(env.pos.clone())
    private = paper_n3_private_rewards(torch.stack(positions).double())  # [T, E, 3]
    for e, row in enumerate(rows(run / "metrics.csv")):
        per_agent = [float(row[f"reward_agent_{i}"]) for i in range(3)]
        assert per_agent == pytest.approx(private[:, e].mean(dim=0).tolist(), rel=1e-5)
        assert max(per_agent) < 0


@pytest.mark.parametrize("algo", ["mad3pg", "dqn"])
def test_resume_after_the_replay_buffer_wrapped_gives_the_uninterrupted_run(tmp_path, algo):
    """A replay of 777 transitions, 500 written per round of 10 × 50 steps: at the checkpoint
    (episode 20, 1000 transitions) it has wrapped and its write position is mid-buffer
    (1000 − 777 = 223); the resumed run must still be the uninterrupted one, bit for bit."""
    config = tiny(algo=algo, episode_length=50, buffer_size=777, learning_starts=300)
    whole = train(config, tmp_path / "whole", progress=False)
    part = train(config, tmp_path / "part", progress=False, stop_after_episodes=30)
    buffer = torch.load(part / "checkpoint.pt")["buffer"]
    assert torch.load(part / "checkpoint.pt")["episode"] == 20
    assert (buffer["size"], buffer["position"]) == (777, 1000 - 777)
    assert len(rows(part / "metrics.csv")) == 30
    train(None, part, resume=True, progress=False)
    assert rows(part / "metrics.csv") == rows(whole / "metrics.csv")
    assert rows(part / "evaluations.csv") == rows(whole / "evaluations.csv")
    assert (part / "evaluations.jsonl").read_text() == (whole / "evaluations.jsonl").read_text()
    done, expected = (json.loads((run / "eval.json").read_text()) for run in (part, whole))
    done.pop("wall_seconds"), expected.pop("wall_seconds")
    assert done == expected
    # and the final replays are the same transitions in the same slots
    replays = [torch.load(run / "checkpoint.pt")["buffer"] for run in (part, whole)]
    assert replays[0].keys() == replays[1].keys()
    for key in replays[0]:
        value, other = replays[0][key], replays[1][key]
        assert torch.equal(value, other) if torch.is_tensor(value) else value == other, key


@pytest.mark.parametrize("algo", ["mad3pg", "dqn", "ppo"])
def test_losses_csv_holds_the_mean_of_what_each_update_returned(tmp_path, monkeypatch, algo):
    options = dict(algo=algo, episodes=8, num_envs=4, eval_every=0, final_eval_episodes=4)
    if algo != "ppo":
        options.update(batch_size=32, learning_starts=300, update_every=50)
    config = config_from_options(options)
    returned = []  # what every update (or PPO rollout) handed back, per round

    import mad3pg.training.loop as loop

    real_build = loop.build_learner

    def spying_build(cfg):
        learner = real_build(cfg)
        method = "learn" if algo == "ppo" else "update"
        real = getattr(learner, method)

        def spy(*args):
            result = real(*args)
            returned.append({k: v.clone() for k, v in result.items() if k != "updates"})
            return result

        setattr(learner, method, spy)
        return learner

    monkeypatch.setattr(loop, "build_learner", spying_build)
    run = train(config, tmp_path / "run", progress=False)
    with open(run / "losses.csv", newline="") as file:
        table = list(csv.DictReader(file))
    learner = real_build(config)
    assert list(table[0]) == ["episode", "updates", *learner.DIAGNOSTICS]
    metrics = rows(run / "metrics.csv", drop=())
    # off-policy: 3 updates by episode 4 (transitions 400: 1 at 300 + 2 more at 350, 400),
    # 8 in episodes 5-8; PPO: one rollout per round, epochs × minibatches steps each
    counts = [int(r["updates"]) for r in table]
    assert [int(r["episode"]) for r in table] == [4, 8]
    assert sum(counts) == int(metrics[-1]["updates"])
    first = returned[: counts[0]] if algo != "ppo" else returned[:1]
    for name in learner.DIAGNOSTICS:
        by_hand = torch.stack([r[name] for r in first]).mean().item()
        assert float(table[0][name]) == pytest.approx(by_hand, rel=1e-5), name
    if algo == "mad3pg":
        assert all(float(r["critic_loss"]) >= 0 and float(r["critic_grad_norm"]) > 0 for r in table)
    if algo == "ppo":
        assert all(0 <= float(r["clip_fraction"]) <= 1 for r in table)
        # log σ starts at 0: the entropy of the unit Gaussian in 2 dimensions, 2·½·log(2πe)
        assert float(table[0]["entropy"]) == pytest.approx(math.log(2 * math.pi * math.e), rel=1e-3)


def test_resume_gives_the_same_losses(tmp_path):
    options = dict(episodes=8, num_envs=4, eval_every=0, final_eval_episodes=4, batch_size=32)
    options.update(learning_starts=300, update_every=50, checkpoint_every=4)
    whole = train(config_from_options(options), tmp_path / "whole", progress=False)
    part = train(config_from_options(options), tmp_path / "part", stop_after_episodes=4)
    with open(part / "losses.csv", "a") as file:
        file.write("8,5,0.1,0.2")  # a row of the lost stretch, cut by the kill
    train(None, part, resume=True, progress=False)
    assert rows(part / "losses.csv", drop=()) == rows(whole / "losses.csv", drop=())


def test_best_snapshot_is_chosen_on_held_out_starts_and_evaluated_apart(tmp_path, capsys):
    run = train(tiny(episodes=60), tmp_path / "run", progress=False)  # snapshots 20, 40, 60
    held_out = {  # each snapshot's score on 6 starts of seed 0, one policy file at a time
        int(p.stem.split("_")[1]): evaluate_run(p, episodes=6, seed=0, out=tmp_path / p.name)[0]
        for p in (run / "policies").glob("episode_*.pt")
    }
    best = max(held_out, key=lambda e: held_out[e]["tracking_reward"])
    assert best != max(held_out)  # an earlier snapshot, not the final policy again
    out = tmp_path / "best.json"
    assert main(["evaluate", str(run), "--best-snapshot", "6", "--out", str(out)]) == 0
    assert f"after episode {best}" in capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result["policy_episode"] == best and result["selection"]["seed"] == 0
    scores = {s["episode"]: s["tracking_reward"] for s in result["selection"]["snapshots"]}
    assert scores == {e: r["tracking_reward"] for e, r in held_out.items()}
    # then evaluated on the run's own evaluation starts, as its final policy is
    alone, _ = evaluate_run(run / "policies" / f"episode_{best:06d}.pt", out=tmp_path / "x.json")
    assert result["episode_rewards"] == alone["episode_rewards"]
    with pytest.raises(RunFolderError, match="needs --out"):
        evaluate_run(run, selection_episodes=6)
    with pytest.raises(RunFolderError, match="choose another --out"):
        evaluate_run(run, selection_episodes=6, out=run / "eval.json")
    compact_run(run)  # a compact record keeps only its final actor
    with pytest.raises(RunFolderError, match="no snapshots"):
        evaluate_run(run, selection_episodes=6, out=out, overwrite=True)
