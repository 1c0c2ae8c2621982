"""The distributed consensus-tracking controller: a control-theory yardstick, no learning.

The classical second-order consensus law for leader tracking on the graph (A, B) the paper's
model comes from (Ren and Beard's consensus tracking):

    u_i = clip(K_p·[Σ_j α_ij (p_j − p_i) + β_i (p_T − p_i)]
               + K_d·[Σ_j α_ij (v_j − v_i) + β_i (v_T − v_i)], −1, 1)

computed from o_i alone: eq. (8) already holds the α/β-weighted relative positions and
velocities of agent i's neighbours and target in its slots after its own (p_i, v_i), and
padding slots are zero. So the controller has exactly the information a learned actor has.

The default gains come from ``grid_search`` on training starts, not the evaluation ones
(``experiments/consensus_gains.py``, results in ``results/consensus_gains.md``).
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from mad3pg.algorithms.learner import FixedController, Learner, LearnerSpec
from mad3pg.env.tracking import TrackingConfig
from mad3pg.evaluation import evaluate_policy
from mad3pg.options import require_field_types, require_non_negative
from mad3pg.topology import Topology


@dataclass(frozen=True)
class ConsensusConfig:
    """The gains of the consensus law, chosen by grid search on paper-n3 (see module doc)."""

    gain_p: float = 4.0
    """K_p, the gain on the weighted relative positions."""
    gain_d: float = 1.0
    """K_d, the gain on the weighted relative velocities."""

    def __post_init__(self) -> None:
        require_field_types(self)
        require_non_negative(self, ("gain_p", "gain_d"))


def slot_sums(obs: torch.Tensor, slot_width: int = 4) -> torch.Tensor:
    """The law's two sums, Σ_j α_ij (p_j − p_i) + β_i (p_T − p_i) and the same in velocities,
    from eq. (8)'s slots: obs [E, N, D] -> [E, N, 4]. ``slot_width`` 5: each slot ends with a
    link flag (``mad3pg.env.links``); a down link's slot is zero, so the sum runs over the
    links that are up."""
    return obs[..., 4:].unflatten(-1, (-1, slot_width))[..., :4].sum(dim=-2)


def consensus_action(
    obs: torch.Tensor, gain_p: float, gain_d: float, slot_width: int = 4
) -> torch.Tensor:
    """The law above on observations [E, N, D] -> actions [E, N, 2] (``slot_sums``)."""
    slots = slot_sums(obs, slot_width)
    return (gain_p * slots[..., :2] + gain_d * slots[..., 2:]).clamp(-1.0, 1.0)


class Consensus(FixedController):
    """The controller behind the learner contract: it acts and never learns."""

    def __init__(self, config: ConsensusConfig | None = None, slot_width: int = 4) -> None:
        self.config = config or ConsensusConfig()
        self.slot_width = slot_width

    @classmethod
    def from_spec(
        cls,
        spec: LearnerSpec,
        config: ConsensusConfig,
        *,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
    ) -> Consensus:
        return cls(config, slot_width=spec.slot_width)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, exploration: float = 0.0, generator=None) -> torch.Tensor:
        return consensus_action(obs, self.config.gain_p, self.config.gain_d, self.slot_width)


def grid_search(
    topology: Topology,
    env_config: TrackingConfig,
    gains_p: Sequence[float],
    gains_d: Sequence[float],
    episodes: int,
    seed: int,
) -> list[dict]:
    """Evaluation tracking reward of every (K_p, K_d) on the same ``episodes`` starts drawn
    from ``seed``, best first."""
    results = []
    for gain_p, gain_d in itertools.product(gains_p, gains_d):
        result = evaluate_policy(
            functools.partial(consensus_action, gain_p=gain_p, gain_d=gain_d),
            topology,
            env_config,
            episodes,
            seed,
        )
        results.append({"gain_p": gain_p, "gain_d": gain_d, **result})
    return sorted(results, key=lambda r: -r["tracking_reward"])


if TYPE_CHECKING:  # the type checker holds the learner to its kind's contract (learner.py)
    _contract: type[Learner] = Consensus
