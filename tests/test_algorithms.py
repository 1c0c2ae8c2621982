"""Every registered algorithm through the same CLI and loop: train, checkpoint, reload, resume,
evaluate; the registry's flags and option routing; PPO and DQN learn on paper-n3."""

import csv
import json

import pytest
import torch

from mad3pg.algorithms.registry import ALGORITHMS, OFF_POLICY, ON_POLICY
from mad3pg.cli import main
from mad3pg.env.tracking import TrackingConfig, TrackingEnv
from mad3pg.evaluation import bind_policy, evaluate_policy, random_policy
from mad3pg.training import TrainConfig, build_learner, load_policy, train
from mad3pg.training.config import config_from_options

RUN = dict(
    episodes=20,
    num_envs=5,
    eval_every=10,
    eval_episodes=4,
    final_eval_episodes=8,
    checkpoint_every=10,
    snapshot_every=10,
)
LEARNER = {
    OFF_POLICY: dict(batch_size=32, learning_starts=200, buffer_size=2000, update_every=20),
    ON_POLICY: dict(epochs=2, minibatches=2),
}


def tiny_options(algo: str) -> dict:
    return {"algo": algo, **RUN, **LEARNER.get(ALGORITHMS[algo].training, {})}


def as_flags(options: dict) -> list[str]:
    return [x for k, v in options.items() for x in ("--" + k.replace("_", "-"), str(v))]


def rows(path):
    with open(path, newline="") as file:
        return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in csv.DictReader(file)]


def test_the_catalogue_holds_the_six_built_in_methods_with_their_flags():
    flags = {a.name: (a.training, a.actions, a.critic_view) for a in ALGORITHMS.values()}
    assert {name: flags[name] for name in BUILT_IN} == BUILT_IN


BUILT_IN = {
    "mad3pg": ("off-policy", "continuous", "neighbours"),
    "maddpg": ("off-policy", "continuous", "all"),
    "ddpg": ("off-policy", "continuous", "self"),
    "ppo": ("on-policy", "continuous", "self"),
    "dqn": ("off-policy", "discrete", "self"),
    "consensus": ("fixed", "continuous", None),
}


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_every_algorithm_trains_checkpoints_resumes_and_evaluates_through_the_cli(
    tmp_path, algo, capsys
):
    options = tiny_options(algo)
    whole = tmp_path / "whole"
    assert main(["train", *as_flags(options), "--out", str(whole)]) == 0
    assert "tracking reward" in capsys.readouterr().out
    config = TrainConfig.load(whole / "config.json")
    assert config.algo == algo and config.env.actions == ALGORITHMS[algo].actions
    result = json.loads((whole / "eval.json").read_text())
    assert result["algo"] == algo and result["episodes"] == 8

    # the checkpoint reloads into a fresh learner that acts as the saved policy does
    learner = build_learner(config)
    learner.load_state_dict(torch.load(whole / "checkpoint.pt")["learner"])
    env = TrackingEnv("paper-n3", num_envs=6)
    obs = env.reset(seed=3)
    policy = load_policy(whole)
    bind_policy(learner, env)  # the MPC plans from the env's state; others ignore it
    bind_policy(policy, env)
    assert torch.equal(learner.act(obs), policy(obs))
    expected_shape = (6, 3) if config.env.actions == "discrete" else (6, 3, 2)
    assert policy(obs).shape == expected_shape

    # killed after 15 episodes (last checkpoint at 10), resumed through the CLI
    part = train(config_from_options(options), tmp_path / "part", stop_after_episodes=15)
    assert main(["train", "--resume", "--out", str(part)]) == 0
    assert rows(part / "metrics.csv") == rows(whole / "metrics.csv")
    assert rows(part / "evaluations.csv") == rows(whole / "evaluations.csv")
    resumed = json.loads((part / "eval.json").read_text())
    assert resumed["tracking_reward"] == result["tracking_reward"]

    assert main(["evaluate", str(whole)]) == 0
    again = json.loads((whole / "eval.json").read_text())
    assert again["tracking_reward"] == result["tracking_reward"]


def test_options_are_routed_to_the_chosen_algorithm(capsys):
    ppo = config_from_options({"algo": "ppo", "lr": 1e-3})
    assert type(ppo.learner).__name__ == "PPOConfig" and ppo.learner.lr == 1e-3
    dqn = config_from_options({"algo": "dqn"})
    assert dqn.env.actions == "discrete" and dqn.learner.gamma == 0.95
    paper = config_from_options({"algo": "ppo", "gamma": 0.9}, paper_hparams=True)
    assert (paper.learner.lr, paper.learner.gamma, paper.learner.hidden) == (0.01, 0.9, 64)
    with pytest.raises(ValueError, match="'noise_std' does not apply to ppo"):
        config_from_options({"algo": "ppo", "noise_std": 0.2})
    with pytest.raises(ValueError, match="unknown algo 'a2c'"):
        config_from_options({"algo": "a2c"})
    with pytest.raises(ValueError, match="discrete action mode"):
        config_from_options({"algo": "dqn", "actions": "continuous"})
    assert main(["train", "--algo", "consensus", "--batch-size", "8"]) == 2
    assert "'batch_size' does not apply to consensus" in capsys.readouterr().err
    assert main(["train", "--resume", "--out", "x", "--paper-hparams"]) == 2
    assert "drop --paper-hparams" in capsys.readouterr().err


def _random_reward(actions: str) -> float:
    generator = torch.Generator().manual_seed(0)
    if actions == "discrete":

        def policy(obs):
            return torch.randint(5, obs.shape[:2], generator=generator)

    else:
        policy = random_policy(generator)
    env = TrackingConfig(actions=actions)
    return evaluate_policy(policy, "paper-n3", env, 200, seed=1_000_000)["tracking_reward"]


# CI-sized budgets on paper-n3 (POSG, maneuvering target). Measured on seeds 0-2:
# PPO -0.018/-0.019/-0.016 (1.5 s), DQN -0.022/-0.018/-0.012 (6 s); random continuous -0.35,
# random discrete moves -0.39. Required: 10x better than random.
@pytest.mark.slow
@pytest.mark.parametrize(
    "options",
    [
        dict(algo="ppo", episodes=200, num_envs=20),
        dict(
            algo="dqn",
            episodes=400,
            num_envs=20,
            learning_starts=5000,
            update_every=10,
            batch_size=256,
            epsilon_fraction=0.3,
        ),
    ],
    ids=["ppo", "dqn"],
)
def test_ppo_and_dqn_beat_a_random_policy_on_paper_n3(tmp_path, options):
    config = config_from_options(
        {**options, "eval_every": 0, "final_eval_episodes": 200, "snapshot_every": 0}
    )
    run = train(config, tmp_path / "run")
    learned = json.loads((run / "eval.json").read_text())["tracking_reward"]
    random = _random_reward(config.env.actions)
    assert learned > random / 10, (learned, random)


def test_default_env_copies_per_algorithm_and_on_a_change_of_algorithm():
    assert [TrainConfig(algo=a).num_envs for a in ("mad3pg", "maddpg", "ddpg")] == [250] * 3
    assert [TrainConfig(algo=a).num_envs for a in ("ppo", "dqn", "consensus")] == [50] * 3
    assert TrainConfig(algo="ppo", num_envs=10).num_envs == 10
    assert config_from_options({"algo": "ppo"}).num_envs == 50  # the base's default followed
    chosen = config_from_options({"num_envs": 25})
    assert config_from_options({"algo": "ppo"}, base=chosen).num_envs == 25  # a choice kept


def test_a_config_saved_before_the_clipping_option_resumes_with_the_old_clipping():
    saved = TrainConfig(algo="mad3pg").to_dict()
    assert TrainConfig.from_dict(saved).learner.grad_clip_scope == "tensor"
    del saved["learner"]["grad_clip_scope"]  # as in run folders made before the option
    assert TrainConfig.from_dict(saved).learner.grad_clip_scope == "network"
