"""Message rounds (``--message-rounds R``): the shared actor's agents talk along the graph's
links before acting, so an action reads exactly the R-hop in-neighbourhood, each round an
α-weighted mean of the neighbours' messages."""

import pytest
import torch
from torch.nn import functional as F

from mad3pg.algorithms.set_encoders import SharedActor
from mad3pg.env.tracking import SlotLayout, TrackingEnv
from mad3pg.topology import Topology
from mad3pg.training.config import config_from_options

# a directed chain: i listens to i − 1; agent 0 alone sees the target
CHAIN = Topology([[1.0 if j == i - 1 else 0.0 for j in range(6)] for i in range(6)],
                 [1, 0, 0, 0, 0, 0], name="chain-6")  # fmt: skip
# agent 2 listens to 0 (α = 1) and 1 (α = 3); 1 listens to 0; 0 sees the target
FAN = Topology([[0, 0, 0], [1, 0, 0], [1, 3, 0]], [2, 0, 0], name="fan-3")


def _obs(topology: Topology) -> torch.Tensor:
    return TrackingEnv(topology, num_envs=3).reset(seed=2)


@pytest.mark.parametrize("rounds", [0, 1, 2, 3])
def test_an_action_reads_exactly_the_agents_within_r_hops_upstream(rounds):
    """Agent 5's observation already holds agent 4's relative state; R rounds add the
    observations of agents 4, ..., 5 − R, and nothing further up the chain."""
    torch.manual_seed(0)
    actor, layout, obs = (
        SharedActor(4, 16, message_rounds=rounds),
        SlotLayout.build(CHAIN),
        _obs(CHAIN),
    )
    base = actor(obs, layout)[:, 5]
    for j in range(6):
        changed = obs.clone()
        changed[:, j] += torch.randn_like(changed[:, j])
        moved = not torch.allclose(actor(changed, layout)[:, 5], base)
        assert moved == (j >= 5 - rounds), (rounds, j)


def test_one_round_is_the_alpha_weighted_mean_of_the_neighbours_messages():
    torch.manual_seed(1)
    actor, layout, obs = SharedActor(4, 8, message_rounds=1), SlotLayout.build(FAN), _obs(FAN)
    h = actor.encoder(obs, layout)  # [E, 3, H]
    m = F.relu(actor.message(h))
    heard = torch.stack([torch.zeros_like(m[:, 0]), m[:, 0], (1 * m[:, 0] + 3 * m[:, 1]) / 4], 1)
    after = F.relu(actor.update(torch.cat([h, heard], dim=-1)))
    expected = torch.tanh(actor.out(F.relu(actor.hidden(after))))
    torch.testing.assert_close(actor(obs, layout), expected)


def test_no_rounds_is_the_plain_actor_drawn_the_same():
    torch.manual_seed(3)
    plain = SharedActor(4, 16)
    torch.manual_seed(3)
    talking = SharedActor(4, 16, message_rounds=2)
    shared = plain.state_dict()
    assert all(torch.equal(v, talking.state_dict()[k]) for k, v in shared.items())
    assert set(talking.state_dict()) - set(shared) == {
        "message.weight",
        "message.bias",
        "update.weight",
        "update.bias",
    }


def test_message_rounds_are_refused_without_shared_parameters_fixed_links_or_a_count():
    with pytest.raises(ValueError, match="message_rounds needs share_params"):
        config_from_options({"algo": "ppo", "message_rounds": 1})
    with pytest.raises(ValueError, match="message_rounds"):
        config_from_options({"algo": "ppo", "share_params": True, "message_rounds": -1})
    with pytest.raises(ValueError, match="it is an option of ppo"):
        config_from_options({"algo": "mad3pg", "share_params": True, "message_rounds": 1})
    from mad3pg.training import train

    faulty = {"algo": "ppo", "share_params": True, "message_rounds": 1, "link_failure": 0.1,
              "episodes": 5, "num_envs": 5}  # fmt: skip
    with pytest.raises(ValueError, match="message_rounds needs fixed links"):
        train(config_from_options(faulty), None, progress=False)
    layout = SlotLayout.build(FAN)
    by_hand = SlotLayout(layout.neighbour, layout.target, layout.weight, layout.width)
    with pytest.raises(ValueError, match="source"):
        SharedActor(4, 8, message_rounds=1)(_obs(FAN), by_hand)
