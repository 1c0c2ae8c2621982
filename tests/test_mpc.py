"""The full-information MPC: a one-step plan worked by hand, its model against the env, the
plan's optimality, that it beats the consensus law, and the CLI on its run folder."""

import functools
import json

import torch

from mad3pg.algorithms.consensus import ConsensusConfig, consensus_action
from mad3pg.algorithms.mpc import MPC, MPCConfig, PlanModel, plan_actions, predict
from mad3pg.cli import main
from mad3pg.env import physics
from mad3pg.env.tracking import TrackingConfig, TrackingEnv
from mad3pg.evaluation import bind_policy, evaluate_policy
from mad3pg.topology import Topology, resolve_topology


def test_a_one_step_plan_is_the_greedy_action_worked_from_the_physics():
    env = TrackingEnv(Topology([[0.0]], [1.0], name="one"), num_envs=1, target="static")
    env.reset(seed=0)
    p, v, target = (0.0, 0.0), (0.2, -0.1), (0.01, 0.3)
    env.set_state(torch.tensor([[[*p, *v], [*target, 0.0, 0.0]]]))
    mpc = MPC(env.topology, MPCConfig(horizon=1, first_iterations=50))
    bind_policy(mpc, env)
    action = mpc.act(env.observe())[0, 0]
    # v' = (1 − damping)·v + dt·sensitivity·u/mass, p' = p + dt·v', and r = −m‖p' − p_T‖²:
    # the best u in the box brings each coordinate of p' as near p_T's as it can
    dt, damping, sensitivity, mass = 0.1, 0.25, 5.0, 1.0
    reach = dt * dt * sensitivity / mass  # how far a unit action moves p' (0.05)
    wanted = [(target[c] - p[c] - dt * (1 - damping) * v[c]) / reach for c in range(2)]
    assert [round(w, 9) for w in wanted] == [-0.1, 6.15]  # by hand: (−0.005, 0.3075)/0.05
    expected = torch.tensor(wanted).clamp(-1.0, 1.0)  # (−0.1, 1.0): y saturates
    torch.testing.assert_close(action, expected)


def test_the_model_reproduces_the_env_over_twenty_steps():
    """Contacts off and a constant-velocity target: the model is exact."""
    env = TrackingEnv("paper-n5-a1", num_envs=3, contacts=False, target="linear")
    env.reset(seed=1)
    n, horizon = env.num_agents, 20
    plan = torch.rand(n, horizon, 2, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1
    model = PlanModel.build(env.topology, env.config, horizon)
    positions, target = predict(model, env.state.clone(), plan)  # [N, H, 2, E], [H, 2, E]
    for k in range(horizon):
        env.step(plan[:, k].permute(2, 0, 1))
        torch.testing.assert_close(env.state[:n, :2], positions[:, k], atol=1e-5, rtol=0)
        torch.testing.assert_close(env.state[n, :2], target[k], atol=1e-5, rtol=0)


def test_the_current_contact_force_enters_the_first_step():
    env = TrackingEnv("paper-n3", num_envs=2, target="static")
    env.reset(seed=2)
    env.pos[:, 1] = env.pos[:, 0] + 0.03  # overlapping trackers push each other
    cfg, state = env.config, env.state.clone()
    contact = physics.contact_force(state, physics.ContactPairs.build(3), cfg.tracker_size,
                                    cfg.contact_force, cfg.contact_margin)  # fmt: skip
    assert contact.abs().max() > 0.1
    plan = torch.zeros(3, 1, 2, 2)
    positions, _ = predict(PlanModel.build(env.topology, cfg, 1), state, plan, contact)
    env.step(torch.zeros(2, 3, 2))
    torch.testing.assert_close(env.state[:3, :2], positions[:, 0], atol=1e-6, rtol=0)


def summed_eq9(topology: Topology, k: float, m: float, p, target) -> torch.Tensor:
    """Σ_steps Σ_i r_i of eq. (9), written out: p [N, H, 2, E], target [H, 2, E]."""
    total = torch.zeros(())
    for i in range(topology.num_agents):
        for j in topology.neighbours(i):
            total = total - k * topology.A[i][j] * (p[i] - p[j]).square().sum()
        total = total - m * topology.B[i] * (p[i] - target).square().sum()
    return total


def test_a_plan_solves_its_program_to_the_optimality_conditions():
    """At the solution, autograd's gradient of −Σ eq. (9) vanishes where an action is inside
    [−1, 1] and points out of the box where it is on a bound (the QP's KKT conditions)."""
    env = TrackingEnv("paper-n5-a2", num_envs=4)
    env.reset(seed=3)
    cfg, horizon = env.config, 10
    model = PlanModel.build(env.topology, cfg, horizon)
    start = torch.zeros(5, horizon, 2, 4)
    plan = plan_actions(model, env.state, start, iterations=3000).requires_grad_()
    p, target = predict(model, env.state, plan)
    (-summed_eq9(env.topology, cfg.reward_k, cfg.reward_m, p, target)).backward()
    gradient = plan.grad
    inside = plan.detach().abs() < 1 - 1e-4
    assert gradient[inside].abs().max() < 1e-3
    assert (gradient * plan.detach().sign())[~inside].max() <= 1e-3  # descent leaves the box


def test_it_beats_the_consensus_law_on_the_same_starts():
    env_config = TrackingConfig()
    mpc = MPC(resolve_topology("paper-n3"))
    ours = evaluate_policy(mpc.act, "paper-n3", env_config, 20, seed=1_000_000)
    gains = ConsensusConfig()
    law = functools.partial(consensus_action, gain_p=gains.gain_p, gain_d=gains.gain_d)
    theirs = evaluate_policy(law, "paper-n3", env_config, 20, seed=1_000_000)
    # measured (20 starts): MPC −0.00384, the law −0.00451 (200 starts: −0.00404, −0.00471)
    assert ours["tracking_reward"] > theirs["tracking_reward"]


def test_link_faults_leave_its_actions_alone():
    """It reads the true state, and eq. (9) is scored over the whole graph."""
    graph = resolve_topology("paper-n3")
    faulty = TrackingConfig(link_failure=0.5)
    perfect = evaluate_policy(MPC(graph).act, graph, TrackingConfig(), 4, seed=7)
    failing = evaluate_policy(MPC(graph).act, graph, faulty, 4, seed=7)
    assert failing["tracking_reward"] == perfect["tracking_reward"]


def test_train_evaluate_and_render_work_on_its_run_folder(tmp_path, capsys):
    run = tmp_path / "mpc"
    flags = ["--episodes", "4", "--num-envs", "2", "--eval-every", "2", "--eval-episodes", "2",
             "--final-eval-episodes", "6", "--horizon", "8", "--iterations", "10"]  # fmt: skip
    assert main(["train", "--algo", "mpc", *flags, "--out", str(run)]) == 0
    result = json.loads((run / "eval.json").read_text())
    assert result["algo"] == "mpc" and result["episodes"] == 6
    assert json.loads((run / "config.json").read_text())["learner"]["horizon"] == 8
    assert main(["evaluate", str(run), "--out", str(tmp_path / "again.json")]) == 0
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["tracking_reward"] == result["tracking_reward"]  # one deterministic run
    assert main(["render", str(run), "--out", str(tmp_path / "episode.png")]) == 0
    assert (tmp_path / "episode.png").stat().st_size > 0


def test_the_solver_iterations_follow_the_plans_conditioning():
    """FISTA needs iterations ∝ √κ(Q): the defaults up to κ = 100, scaled by √(κ/100) above."""
    config = TrackingConfig()

    def iterations(graph: str, **options) -> tuple[int, int]:
        model = PlanModel.build(resolve_topology(graph), config, 20)
        return MPCConfig(**options).solver_iterations(model.condition)

    assert iterations("paper-n3") == (30, 500)  # κ = 16
    assert iterations("tree-10") == (30, 500)  # κ = 84
    steps, first = iterations("grid-10x10")  # κ = λ_max/λ_min = 1.561 / 6.05e-4 ≈ 2580
    assert steps == 153 and first == 1530
    assert iterations("grid-10x10", iterations=40, first_iterations=100) == (40, 100)
