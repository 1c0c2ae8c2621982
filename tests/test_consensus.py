"""The consensus-tracking controller: the formula on a hand-built world, and it tracks."""

import pytest
import torch

from mad3pg.algorithms.consensus import (
    Consensus,
    ConsensusConfig,
    consensus_action,
    cross_entropy_search,
    grid_search,
    linear_local_action,
    search_linear_gains,
    tune_gains,
)
from mad3pg.env.tracking import SlotLayout, TrackingConfig, TrackingEnv
from mad3pg.evaluation import evaluate_policy, random_policy
from mad3pg.topology import Topology, resolve_topology

# agent 0 listens to 1 (α = 0.5) and 2 (α = 2), 1 to 0; 2 has no neighbour but sees the target
ALPHA = [[0.0, 0.5, 2.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
BETA = [0.0, 0.0, 3.0]


def _hand_built_world():
    """-> (graph, env, p, v): the env's copy 0 holds positions p and velocities v, the target
    last, with no contacts and a static target."""
    top = Topology(ALPHA, BETA, name="weighted")
    env = TrackingEnv(top, contacts=False, target="static")
    env.reset(seed=0)
    p = torch.tensor([[0.1, 0.2], [0.3, -0.1], [-0.2, 0.05], [0.15, 0.1]])  # trackers, target
    v = torch.tensor([[0.05, 0.0], [-0.02, 0.03], [0.01, -0.04], [0.0, 0.0]])
    env.pos[0], env.vel[0] = p, v
    return top, env, p, v


def test_action_on_a_hand_built_world_equals_the_formula():
    """u_i = clip(K_p·[Σ_j α_ij (p_j − p_i) + β_i (p_T − p_i)] + K_d·[same with v]), written
    out from positions and velocities, not from the observation's layout."""
    alpha, beta = ALPHA, BETA
    top, env, p, v = _hand_built_world()
    gain_p, gain_d = 0.7, 0.4
    u = consensus_action(env.observe(), gain_p, gain_d)[0]  # [N, 2]
    for i in range(3):
        position = sum(alpha[i][j] * (p[j] - p[i]) for j in range(3)) + beta[i] * (p[3] - p[i])
        velocity = sum(alpha[i][j] * (v[j] - v[i]) for j in range(3)) + beta[i] * (v[3] - v[i])
        expected = (gain_p * position + gain_d * velocity).clamp(-1, 1)
        torch.testing.assert_close(u[i], expected)
    # far away, the law saturates at the action bound
    env.pos[0, 3] = torch.tensor([50.0, -50.0])
    assert consensus_action(env.observe(), gain_p, gain_d)[0, 2].tolist() == [1.0, -1.0]


def test_the_linear_law_on_a_hand_built_world_equals_its_formula():
    """u_i = clip(g_1 S_p + g_2 S_v + g_3 T_p + g_4 T_v + g_5 v_i + (g_6 S_p + g_7 S_v) / d_i),
    each gain distinct, written out from positions and velocities; agent 2 has no neighbour
    (d_i = 0 divides by 1), agent 0 two of different weights."""
    alpha, beta = ALPHA, BETA
    top, env, p, v = _hand_built_world()
    g = (0.7, 0.4, 0.3, -0.2, -0.5, 0.6, -0.9)
    u = linear_local_action(env.observe(), g, SlotLayout.build(top))[0]  # [N, 2]
    for i in range(3):
        s_p = sum(alpha[i][j] * (p[j] - p[i]) for j in range(3))
        s_v = sum(alpha[i][j] * (v[j] - v[i]) for j in range(3))
        t_p, t_v = beta[i] * (p[3] - p[i]), beta[i] * (v[3] - v[i])
        degree = max(1, sum(a > 0 for a in alpha[i]))
        expected = (g[0] * s_p + g[1] * s_v + g[2] * t_p + g[3] * t_v + g[4] * v[i]
                    + (g[5] * s_p + g[6] * s_v) / degree).clamp(-1, 1)  # fmt: skip
        torch.testing.assert_close(u[i], expected)


def test_it_tracks_far_better_than_random():
    env_config = TrackingConfig()
    controller = Consensus(ConsensusConfig())
    ours = evaluate_policy(controller.act, "paper-n3", env_config, 200, seed=5)
    random = evaluate_policy(
        random_policy(torch.Generator().manual_seed(0)), "paper-n3", env_config, 200, seed=5
    )
    # rewards are negative distances: better is closer to zero. Measured: about −0.005
    # against −0.36, so ours must lose at most a twentieth of what the random policy loses
    assert random["tracking_reward"] < 0
    assert ours["tracking_reward"] > random["tracking_reward"] / 20
    assert ours["final_distance_mean"] < 0.2


def test_grid_search_ranks_the_gains():
    graph = resolve_topology("paper-n3")
    results = grid_search(graph, TrackingConfig(), [0.1, 4.0], [0.0, 1.0], 20, seed=3)
    rewards = [r["tracking_reward"] for r in results]
    assert rewards == sorted(rewards, reverse=True) and len(results) == 4
    assert (results[0]["gain_p"], results[0]["gain_d"]) == (4.0, 1.0)


def test_tune_gains_keeps_the_best_of_its_grid_and_the_whole_grid():
    """K_p = 0.25 is far too soft on paper-n3 (results/consensus_gains.md); the best entry's
    score is the law's own evaluation on the same starts, and c joins the keys only when
    searched."""
    graph, config = resolve_topology("paper-n3"), TrackingConfig()
    found = tune_gains(graph, config, 10, seed=0, gains_p=(0.25, 4.0), gains_d=(1.0,))
    assert (found["gain_p"], found["gain_d"]) == (4.0, 1.0) and "contact_compensation" not in found
    assert [set(entry) for entry in found["grid"]] == [{"gain_p", "gain_d", "tracking_reward"}] * 2
    law = evaluate_policy(Consensus(ConsensusConfig(4.0, 1.0)).act, graph, config, 10, 0)
    assert found["grid"][0]["tracking_reward"] == law["tracking_reward"]
    assert found["grid"][0]["tracking_reward"] > found["grid"][1]["tracking_reward"]
    seen = []
    with_c = tune_gains(graph, config, 10, 0, (4.0,), (1.0,), (0.0, 1.0), seen.append)
    assert with_c["contact_compensation"] in (0.0, 1.0) and len(with_c["grid"]) == 2 == len(seen)
    assert {entry["contact_compensation"] for entry in with_c["grid"]} == {0.0, 1.0}


def test_contact_compensation_cancels_the_observed_neighbours_push_alone():
    """c = 1: the law plus −f̂_0 / sensitivity, f̂_0 the contact force of agent 0's observed
    neighbour (slot weight α = 0.5, divided out) by the formula, written out by hand; an
    overlapping tracker agent 0 does not observe adds nothing, and c = 0 is the law."""
    import math

    from mad3pg.algorithms.learner import LearnerSpec
    from mad3pg.env.physics import ContactModel

    top = Topology([[0.0, 0.5, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [1.0, 0.0, 0.0])
    env = TrackingEnv(top, target="static")
    env.reset(seed=0)
    env.pos[0] = torch.tensor([[0.0, 0.0], [0.06, 0.0], [0.0, -0.07], [0.3, 0.4]])
    env.vel[0] = 0.0
    obs = env.observe()
    spec = LearnerSpec(top, tuple(env.obs_sizes), env.obs_dim, contact=ContactModel.of(env.config))
    law = Consensus.from_spec(spec, ConsensusConfig(0.2, 0.0, contact_compensation=1.0))
    # tracker 1 at d = 0.06 < 0.1 pushes tracker 0 along (p_0 − p_1)/d = (−1, 0) with
    # 100·1e-3·log(1 + exp(0.04/1e-3)); tracker 2 overlaps too but 0 does not observe it
    push = 100.0 * 1e-3 * math.log1p(math.exp(0.04 / 1e-3))
    cancel = torch.tensor([push / 5.0, 0.0])  # −(−push, 0)/sensitivity
    expected = (consensus_action(obs, 0.2, 0.0)[0, 0] + cancel).clamp(-1, 1)  # before the clip
    torch.testing.assert_close(law.act(obs)[0, 0], expected)
    assert law.act(obs)[0, 0, 0] > consensus_action(obs, 0.2, 0.0)[0, 0, 0] + 0.1
    plain = Consensus.from_spec(spec, ConsensusConfig(0.2, 0.0))
    assert torch.equal(plain.act(obs), consensus_action(obs, 0.2, 0.0))
    flagged = TrackingEnv(top, target="static", link_flags=True)  # slots of width 5, all up
    flagged.reset(seed=0)
    flagged.pos[0], flagged.vel[0] = env.pos[0], 0.0
    links = LearnerSpec(top, tuple(flagged.obs_sizes), flagged.obs_dim, 5,
                        flagged.links.slots, contact=ContactModel.of(flagged.config))  # fmt: skip
    with_flags = Consensus.from_spec(links, ConsensusConfig(0.2, 0.0, contact_compensation=1.0))
    torch.testing.assert_close(with_flags.act(flagged.observe()), law.act(obs))
    no_contacts = LearnerSpec(top, tuple(env.obs_sizes), env.obs_dim, contact=None)
    blind = Consensus.from_spec(no_contacts, ConsensusConfig(0.2, 0.0, contact_compensation=1.0))
    assert torch.equal(blind.act(obs), consensus_action(obs, 0.2, 0.0))  # an env without them


def test_contact_compensation_takes_a_share_of_the_margin_on_a_grid():
    """On grid-4x5 the pull of the law and the contacts' push fight: cancelling the observed
    push is worth more than retuning the gains (200 training starts: the tuned law −0.0177,
    with c = 1 −0.0163 when measured). The grid search ranks the (K_p, K_d, c)."""
    results = grid_search(resolve_topology("grid-4x5"), TrackingConfig(), [1.5], [0.125], 50,
                          seed=0, contact_compensations=[0.0, 1.0])  # fmt: skip
    assert [r["contact_compensation"] for r in results] == [1.0, 0.0]
    assert results[0]["tracking_reward"] > results[1]["tracking_reward"] * 0.95  # 5% less cost


def test_the_search_climbs_a_known_hill_and_never_reports_worse_than_its_start():
    peak = torch.tensor([1.0, -2.0, 0.5])

    def score(x):
        return -float((x - peak).square().sum())

    start = torch.zeros(3)
    best, best_score, mean, history = cross_entropy_search(
        score, start, torch.ones(3), 20, 32, 8, torch.Generator().manual_seed(0)
    )
    assert best_score == score(best) and best_score > -0.05
    assert torch.allclose(mean, peak, atol=0.2)
    assert [s for _, s in history] == sorted(s for _, s in history)  # the best so far only climbs
    assert history[0][1] >= score(start)


def test_the_search_keeps_searching_from_a_collapsed_spread():
    """Started with no spread, the first population is the start repeated, and so are its
    elites; the floor on the refitted σ (0.02) keeps the later draws apart."""
    drawn = []

    def score(x):
        drawn.append(x.clone())
        return -float(x.square().sum())

    cross_entropy_search(score, torch.ones(2), torch.zeros(2), 2, 200, 2,
                         torch.Generator().manual_seed(0))  # fmt: skip
    first, second = torch.stack(drawn[1:201]), torch.stack(drawn[201:])
    assert torch.equal(first, torch.ones(200, 2))
    assert torch.allclose(second.std(dim=0), torch.full((2,), 0.02), rtol=0.15)


def test_the_searches_read_the_slots_of_their_env_options():
    """Link flags widen every slot by a 0/1 entry; all links up, the laws act as without."""
    topology = resolve_topology("grid-4x5")
    plain, flagged = TrackingConfig(), TrackingConfig(link_flags=True)
    grid = {"gains_p": (1.5, 4.0), "gains_d": (0.25,), "contact_compensations": (0.0, 1.0)}
    assert tune_gains(topology, plain, 3, 0, **grid) == tune_gains(topology, flagged, 3, 0, **grid)
    search = {"contacts": True, "iterations": 1, "population": 3, "elites": 2}
    a = search_linear_gains(topology, plain, 3, 0, **search)
    assert a == search_linear_gains(topology, flagged, 3, 0, **search)


def test_the_linear_search_scores_its_best_and_its_starts_and_draws_follow_the_seed():
    topology = resolve_topology("paper-n3")
    found = search_linear_gains(topology, TrackingConfig(), 4, 0, iterations=2, population=4,
                                elites=2)  # fmt: skip
    layout = SlotLayout.build(topology)
    gains = found["linear_gains"]
    again = evaluate_policy(lambda obs: linear_local_action(obs, gains, layout), topology,
                            TrackingConfig(), 4, 0)["tracking_reward"]  # fmt: skip
    assert len(gains) == 7 and found["tracking_reward"] == again
    assert [i for i, _ in found["history"]] == [0, 1]
    with_c = search_linear_gains(topology, TrackingConfig(), 4, 0, True, 1, 4, 2)
    assert len(with_c["linear_gains"]) == 8 and len(with_c["mean_gains"]) == 8
    other = search_linear_gains(topology, TrackingConfig(), 4, 1, iterations=2, population=4,
                                elites=2)  # fmt: skip
    assert other["mean_gains"] != found["mean_gains"]
    with pytest.raises(ValueError, match="elites must be in 2..population"):
        search_linear_gains(topology, TrackingConfig(), 4, 0, population=4, elites=1)


def test_the_linear_gains_of_the_law_act_as_the_law_and_stand_alone():
    """(K_p, K_d, K_p, K_d, 0, 0, 0, c) is the law with contact_compensation c; linear gains
    beside the law's own are refused by name, as are a wrong count and a non-finite gain."""
    from mad3pg.env.physics import ContactModel

    env = TrackingEnv(resolve_topology("grid-4x5"), num_envs=3)
    env.reset(seed=1)
    env.pos[:, :-1] *= 0.1  # packed: contacts to answer
    obs, layout = env.observe(), SlotLayout.build(env.topology)
    contact = ContactModel.of(env.config)
    law = Consensus(ConsensusConfig(2.0, 0.5, 1.0), layout=layout, contact=contact).act(obs)
    linear = ConsensusConfig(linear_gains=(2.0, 0.5, 2.0, 0.5, 0.0, 0.0, 0.0, 1.0))
    torch.testing.assert_close(Consensus(linear, layout=layout, contact=contact).act(obs), law)
    for bad, named in (({"gain_p": 2.0}, "replaces gain_p"), ({"contact_compensation": 1.0},
                       "replaces contact_compensation")):  # fmt: skip
        with pytest.raises(ValueError, match=named):
            ConsensusConfig(**bad, linear_gains=(1.0,) * 7)
    with pytest.raises(ValueError, match="takes 7 gains, or 8 with c, got 6"):
        ConsensusConfig(linear_gains=(1.0,) * 6)
    with pytest.raises(ValueError, match="must be finite"):
        ConsensusConfig(linear_gains=(1.0,) * 6 + (float("inf"),))
    with pytest.raises(ValueError, match="needs the slot layout"):
        Consensus(linear)


def test_a_linear_search_from_given_gains_starts_there_and_a_narrow_spread_stays_near():
    """Zero iterations of search: the start itself is the best seen. A spread of 1e-4 keeps
    every draw within a few 1e-4 of the start, so the last mean is that close to it."""
    topology = resolve_topology("paper-n3")
    start = [3.0, 0.5, 4.5, 1.5, 0.1, 0.2, -0.1]
    alone = search_linear_gains(topology, TrackingConfig(), 3, 0, iterations=0,
                                start_gains=start)  # fmt: skip
    assert alone["linear_gains"] == pytest.approx(start) and alone["history"] == []
    near = search_linear_gains(topology, TrackingConfig(), 3, 0, iterations=1, population=4,
                               elites=2, start_gains=start, spread=1e-4)  # fmt: skip
    assert near["mean_gains"] == pytest.approx(start, abs=1e-3)
    wide = search_linear_gains(topology, TrackingConfig(), 3, 0, iterations=1, population=4,
                               elites=2, start_gains=start)  # fmt: skip
    assert wide["mean_gains"] != pytest.approx(start, abs=1e-3)
    for bad, named in (({"start_gains": start[:6]}, "start_gains must be 7 finite gains"),
                       ({"start_gains": start, "contacts": True}, "must be 8 finite gains"),
                       ({"spread": 0.0}, "spread must be positive")):  # fmt: skip
        with pytest.raises(ValueError, match=named):
            search_linear_gains(topology, TrackingConfig(), 3, 0, **bad)


def test_a_linear_law_given_beside_a_gain_it_replaces_is_refused_even_at_its_default():
    """The config alone cannot see ``--gain-p 4`` (the default) beside ``--linear-gains``; the
    given options can, and the residual's ``--law-contact-compensation 0`` the same."""
    from mad3pg.training.config import config_from_options

    gains = (1.0,) * 7
    law = {"algo": "consensus", "linear_gains": gains}
    assert config_from_options(law).learner.linear_gains == gains
    with pytest.raises(ValueError, match="option linear_gains replaces gain_p: give one law"):
        config_from_options({**law, "gain_p": ConsensusConfig().gain_p})
    residual = {"algo": "ppo", "share_params": True, "residual_law": True,
                "law_linear_gains": gains}  # fmt: skip
    assert config_from_options(residual).learner.law_linear_gains == gains
    with pytest.raises(ValueError, match="law_linear_gains replaces law_contact_compensation"):
        config_from_options({**residual, "law_contact_compensation": 0.0})
    assert config_from_options({"algo": "consensus", "gain_p": 4.0}).learner.gain_p == 4.0
