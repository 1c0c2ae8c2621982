"""The distributed consensus-tracking controller: a control-theory yardstick, no learning.

The classical second-order consensus law for leader tracking on the graph (A, B) the paper's
model comes from (Ren and Beard's consensus tracking):

    u_i = clip(K_p·[Σ_j α_ij (p_j − p_i) + β_i (p_T − p_i)]
               + K_d·[Σ_j α_ij (v_j − v_i) + β_i (v_T − v_i)], −1, 1)

computed from o_i alone: eq. (8) already holds the α/β-weighted relative positions and
velocities of agent i's neighbours and target in its slots after its own (p_i, v_i), and
padding slots are zero. So the controller has exactly the information a learned actor has.

``contact_compensation`` c adds, before the clip, c × the action that cancels the contact
force of i's observed neighbours, −f̂_i / sensitivity, f̂_i read from the same slots
(``contact_cancelling``). The law alone pulls neighbours together and the contacts push
them apart; on the undirected graphs this is most of what the full-information MPC gains
over the law (``experiments/information_ceiling.py``: on grid-4x5, without a contact model
it keeps 9% of its margin).

The default gains come from ``grid_search`` on training starts, not the evaluation ones
(``experiments/consensus_gains.py``, results in ``results/consensus_gains.md``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import torch

from mad3pg.algorithms.learner import FixedController, Learner, LearnerSpec
from mad3pg.env.physics import ContactModel, push_from
from mad3pg.env.task import Task
from mad3pg.env.tracking import SlotLayout, TrackingConfig
from mad3pg.evaluation import evaluate_policy
from mad3pg.options import require_field_types, require_linear_gains, require_non_negative
from mad3pg.topology import Topology


@dataclass(frozen=True)
class ConsensusConfig:
    """The gains of the consensus law, chosen by grid search on paper-n3 (see module doc)."""

    gain_p: float = 4.0
    """K_p, the gain on the weighted relative positions."""
    gain_d: float = 1.0
    """K_d, the gain on the weighted relative velocities."""
    contact_compensation: float = 0.0
    """c, the weight of the action that cancels the observed neighbours' contact force (0:
    the law of the paper's model)."""
    linear_gains: tuple[float, ...] | None = None
    """The linear local law's 7 gains, or 8 with c (``linear_local_action``; ``mad3pg
    tune-law --family linear`` finds them), in place of gain_p, gain_d and
    contact_compensation."""

    # an option that replaces others: giving both is refused, even at their defaults
    # (``training.config.config_from_options``, which knows what was given)
    REPLACES: ClassVar[dict[str, tuple[str, ...]]] = {
        "linear_gains": ("gain_p", "gain_d", "contact_compensation")
    }

    def __post_init__(self) -> None:
        require_field_types(self)
        require_non_negative(self, ("gain_p", "gain_d", "contact_compensation"))
        if self.linear_gains is None:
            return
        require_linear_gains(self, "linear_gains")
        defaults = ConsensusConfig()
        given = [name for name in ("gain_p", "gain_d", "contact_compensation")
                 if getattr(self, name) != getattr(defaults, name)]  # fmt: skip
        if given:
            raise ValueError(f"option linear_gains replaces {', '.join(given)}: give one law")


def slot_sums(obs: torch.Tensor, slot_width: int = 4) -> torch.Tensor:
    """The law's two sums, Σ_j α_ij (p_j − p_i) + β_i (p_T − p_i) and the same in velocities,
    from eq. (8)'s slots: obs [E, N, D] -> [E, N, 4]. ``slot_width`` 5: each slot ends with a
    link flag (``mad3pg.env.links``); a down link's slot is zero, so the sum runs over the
    links that are up."""
    return obs[..., 4:].unflatten(-1, (-1, slot_width))[..., :4].sum(dim=-2)


def consensus_action(
    obs: torch.Tensor,
    gain_p: float,
    gain_d: float,
    slot_width: int = 4,
    offset: torch.Tensor | None = None,
) -> torch.Tensor:
    """The law above on observations [E, N, D] -> actions [E, N, 2] (``slot_sums``), with
    ``offset`` [E, N, 2] added before the clip."""
    slots = slot_sums(obs, slot_width)
    action = gain_p * slots[..., :2] + gain_d * slots[..., 2:]
    return (action if offset is None else action + offset).clamp(-1.0, 1.0)


def contact_cancelling(obs: torch.Tensor, layout: SlotLayout, model: ContactModel) -> torch.Tensor:
    """The action −f̂_i / sensitivity that cancels the contact force f̂_i of agent i's
    observed neighbours, their relative positions read from eq. (8)'s slots (α_ij·(p_j − p_i)
    divided by α_ij). A down link's slot is zero and adds no force.  obs [E, N, D] -> [E, N, 2]
    """
    neighbour = layout.neighbour
    slots = obs[..., 4:].unflatten(-1, (-1, layout.width))[..., : neighbour.shape[1], :2]
    relative = slots / torch.where(neighbour, layout.weight, 1.0)[..., None]
    return -push_from(relative, neighbour.to(obs.dtype), model) / model.sensitivity


def compensated_action(
    obs: torch.Tensor,
    gain_p: float,
    gain_d: float,
    layout: SlotLayout,
    compensation: tuple[float, ContactModel] | None,
) -> torch.Tensor:
    """The law on ``layout``'s slots; with ``compensation`` (c, the env's contact model),
    plus c × ``contact_cancelling`` before the clip.  obs [E, N, D] -> [E, N, 2]"""
    offset = None
    if compensation is not None:
        weight, model = compensation
        offset = weight * contact_cancelling(obs, layout, model)
    return consensus_action(obs, gain_p, gain_d, layout.width, offset)


# the gains of the linear local law (``linear_local_action``), in order; an eighth is c
LINEAR_GAINS = ("S_p", "S_v", "T_p", "T_v", "v_i", "S_p/d", "S_v/d")


def linear_local_action(
    obs: torch.Tensor,
    gains: Sequence[float],
    layout: SlotLayout,
    contact: ContactModel | None = None,
) -> torch.Tensor:
    """The wider family of laws linear in what o_i holds (``experiments/linear_laws.py``
    searches it),

        u_i = clip(g_1 S_p + g_2 S_v + g_3 T_p + g_4 T_v + g_5 v_i + (g_6 S_p + g_7 S_v) / d_i
                   [+ g_8 · contact_cancelling], −1, 1),

    S_p, S_v the α-weighted sums of the neighbour slots' relative positions and velocities,
    T_p, T_v the target slot's (β-weighted), v_i the agent's own velocity, d_i its number of
    neighbour slots; an eighth gain weighs the action that cancels the observed neighbours'
    contact force under the env's ``contact`` model (None, an env without contacts:
    nothing). (K_p, K_d, K_p, K_d, 0, 0, 0, c) is the consensus law with
    ``contact_compensation`` c.  obs [E, N, D] -> [E, N, 2]"""
    neighbour = layout.neighbour.to(obs.dtype)[..., None]  # [N, K, 1]
    target = layout.target.to(obs.dtype)[..., None]
    degree = neighbour.sum(dim=-2).clamp_min(1.0)  # [N, 1]
    g = list(gains)
    slots = obs[..., 4:].unflatten(-1, (-1, layout.width))[..., : layout.weight.shape[1], :4]
    summed, aimed = (slots * neighbour).sum(dim=-2), (slots * target).sum(dim=-2)
    u = g[0] * summed[..., :2] + g[1] * summed[..., 2:] + g[2] * aimed[..., :2]
    u = u + g[3] * aimed[..., 2:] + g[4] * obs[..., 2:4]
    u = u + (g[5] * summed[..., :2] + g[6] * summed[..., 2:]) / degree
    if len(g) > len(LINEAR_GAINS) and contact is not None:  # no contact force: none to cancel
        u = u + g[7] * contact_cancelling(obs, layout, contact)
    return u.clamp(-1.0, 1.0)


class Consensus(FixedController):
    """The controller behind the learner contract: it acts and never learns. With
    ``contact_compensation`` or ``linear_gains`` it needs the slot layout and the env's
    contact model (from the spec)."""

    def __init__(
        self,
        config: ConsensusConfig | None = None,
        slot_width: int = 4,
        layout: SlotLayout | None = None,
        contact: ContactModel | None = None,
    ) -> None:
        self.config = config or ConsensusConfig()
        self.slot_width = slot_width
        self.layout = layout
        self.contact = contact
        if self.config.linear_gains is not None and layout is None:
            raise ValueError("linear_gains needs the slot layout")
        self.compensation: tuple[float, ContactModel] | None = None
        if self.config.contact_compensation > 0 and contact is not None:
            if layout is None:
                raise ValueError("contact_compensation needs the slot layout")
            self.compensation = self.config.contact_compensation, contact

    @classmethod
    def from_spec(
        cls,
        spec: LearnerSpec,
        config: ConsensusConfig,
        *,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
    ) -> Consensus:
        layout = SlotLayout.build(spec.topology, spec.slot_width, spec.link_slots)
        layout = layout.to(torch.device(device))
        return cls(config, spec.slot_width, layout, spec.contact)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, exploration: float = 0.0, generator=None) -> torch.Tensor:
        config = self.config
        if config.linear_gains is not None and self.layout is not None:  # checked at __init__
            return linear_local_action(obs, config.linear_gains, self.layout, self.contact)
        if self.compensation is None or self.layout is None:
            return consensus_action(obs, config.gain_p, config.gain_d, self.slot_width)
        return compensated_action(obs, config.gain_p, config.gain_d, self.layout,
                                  self.compensation)  # fmt: skip


# the grid ``tune_gains`` searches by default (``mad3pg tune-law``, learning_at_scale.py):
# around the paper-n3 optimum (4, 1), and down to the low gains the grids prefer (several
# neighbours per agent: the sums are larger)
TUNING_GAINS_P = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
TUNING_GAINS_D = (0.0, 0.125, 0.25, 0.5, 1.0, 2.0)
TUNING_CONTACT_COMPENSATIONS = (0.0, 0.5, 1.0)


def _law_layout(topology: Topology, env_config: TrackingConfig) -> SlotLayout:
    """The slots a law reads in the env of ``env_config`` (link flags widen them)."""
    env = Task(topology, env_config).layout
    return SlotLayout.build(topology, env.slot_width, env.link_slots)


def grid_search(
    topology: Topology,
    env_config: TrackingConfig,
    gains_p: Sequence[float],
    gains_d: Sequence[float],
    episodes: int,
    seed: int,
    contact_compensations: Sequence[float] = (),
    on_result: Callable[[dict], object] | None = None,
) -> list[dict]:
    """Evaluation tracking reward of every (K_p, K_d) on the same ``episodes`` starts drawn
    from ``seed``, best first; with ``contact_compensations``, of every (K_p, K_d, c).
    ``on_result`` is called with each result as it comes (progress)."""
    layout, contact = _law_layout(topology, env_config), ContactModel.of(env_config)
    results = []
    searched = contact_compensations or (None,)  # None: the law without, and no such key
    for gain_p, gain_d, c in itertools.product(gains_p, gains_d, searched):
        config = ConsensusConfig(gain_p, gain_d, c or 0.0)
        law = Consensus(config, layout.width, layout, contact)
        result = evaluate_policy(law.act, topology, env_config, episodes, seed)
        compensation = {} if c is None else {"contact_compensation": c}
        results.append({"gain_p": gain_p, "gain_d": gain_d, **compensation, **result})
        if on_result is not None:
            on_result(results[-1])
    return sorted(results, key=lambda r: -r["tracking_reward"])


def tune_gains(
    topology: Topology,
    env_config: TrackingConfig,
    episodes: int = 200,
    seed: int = 0,
    gains_p: Sequence[float] = TUNING_GAINS_P,
    gains_d: Sequence[float] = TUNING_GAINS_D,
    contact_compensations: Sequence[float] = (),
    on_result: Callable[[dict], object] | None = None,
) -> dict:
    """The law's best gains on ``topology`` by ``grid_search``: ``gain_p``, ``gain_d`` (and
    ``contact_compensation`` when searched) with the whole ``grid``, best first, each entry
    its gains and ``tracking_reward``. Tune on training starts (``seed`` 0), not the
    evaluation ones (``TrainConfig.eval_seed``), so that the law's score stays held-out."""
    results = grid_search(topology, env_config, gains_p, gains_d, episodes, seed,
                          contact_compensations, on_result)  # fmt: skip
    keys = ("gain_p", "gain_d", *["contact_compensation"] * bool(contact_compensations),
            "tracking_reward")  # fmt: skip
    grid = [{k: r[k] for k in keys} for r in results]
    return {**{k: grid[0][k] for k in keys[:-1]}, "grid": grid}


# the linear law's search (``search_linear_gains``): from the consensus law, each gain's first
# spread about its scale; an eighth gain, the contact answer's c, from 1
LINEAR_START = (4.0, 1.0, 4.0, 1.0, 0.0, 0.0, 0.0)
LINEAR_FIRST_STD = (1.5, 0.5, 1.5, 0.5, 0.2, 1.5, 0.5)
CONTACT_START, CONTACT_FIRST_STD = 1.0, 0.5
LINEAR_SEARCH = {"iterations": 15, "population": 24, "elites": 6}  # its default sizes


def cross_entropy_search(
    score: Callable[[torch.Tensor], float],
    start: torch.Tensor,
    std: torch.Tensor,
    iterations: int,
    population: int,
    elites: int,
    generator: torch.Generator,
) -> tuple[torch.Tensor, float, torch.Tensor, list]:
    """Maximise ``score`` from ``start`` by the cross-entropy method: each iteration scores
    ``population`` draws of a diagonal Gaussian and refits it to the best ``elites``. ->
    (best candidate seen, its score, last mean, history of (iteration, best score so far))."""
    mean, best, best_score, history = start.clone(), start.clone(), score(start), []
    for iteration in range(iterations):
        candidates = mean + std * torch.randn(population, len(start), generator=generator)
        scores = torch.tensor([score(c) for c in candidates])
        chosen = candidates[scores.argsort(descending=True)[:elites]]
        mean, std = chosen.mean(dim=0), chosen.std(dim=0) + 0.02  # a floor keeps it searching
        if scores.max() > best_score:
            best_score, best = scores.max().item(), candidates[scores.argmax()].clone()
        history.append((iteration, best_score))
    return best, best_score, mean, history


def search_linear_gains(
    topology: Topology,
    env_config: TrackingConfig,
    episodes: int = 100,
    seed: int = 0,
    contacts: bool = False,
    iterations: int = LINEAR_SEARCH["iterations"],
    population: int = LINEAR_SEARCH["population"],
    elites: int = LINEAR_SEARCH["elites"],
    on_result: Callable[[float], object] | None = None,
    start_gains: Sequence[float] | None = None,
    spread: float = 1.0,
) -> dict:
    """The linear local law's gains on ``topology`` (``linear_local_action``; with
    ``contacts`` the eighth, c) by ``cross_entropy_search`` from the consensus law, every
    candidate scored on the same ``episodes`` starts drawn from ``seed``, which also seeds
    the draws. -> ``linear_gains`` (the best seen), ``tracking_reward`` (its score there),
    ``mean_gains`` (the search's last mean) and ``history``. ``on_result`` is called with
    each candidate's score (progress). Search on training starts, as for ``tune_gains``.

    ``start_gains``: start from these gains instead (7, or 8 with ``contacts``), such as a
    law searched on a smaller graph; ``spread`` scales the first draws' spread (below 1:
    a search close to the start)."""
    if not 2 <= elites <= population:  # two or more: a spread to refit
        raise ValueError(f"elites must be in 2..population ({population}), got {elites}")
    if not (spread > 0 and math.isfinite(spread)):
        raise ValueError(f"spread must be positive, got {spread}")
    count = len(LINEAR_GAINS) + contacts
    if start_gains is not None and (len(start_gains) != count or
                                    not all(math.isfinite(g) for g in start_gains)):  # fmt: skip
        raise ValueError(f"start_gains must be {count} finite gains"
                         f"{' (with c)' if contacts else ''}, got {list(start_gains)}")  # fmt: skip
    layout, contact = _law_layout(topology, env_config), ContactModel.of(env_config)

    def score(gains: torch.Tensor) -> float:
        law = gains.tolist()
        policy = lambda obs: linear_local_action(obs, law, layout, contact)  # noqa: E731
        reward = evaluate_policy(policy, topology, env_config, episodes, seed)["tracking_reward"]
        if on_result is not None:
            on_result(reward)
        return reward

    start, std = torch.tensor(LINEAR_START), torch.tensor(LINEAR_FIRST_STD)
    if contacts:
        start = torch.cat([start, torch.tensor([CONTACT_START])])
        std = torch.cat([std, torch.tensor([CONTACT_FIRST_STD])])
    if start_gains is not None:
        start = torch.tensor(list(start_gains), dtype=torch.float32)
    std = std * spread  # × 1.0 is exact: the committed searches' bits
    generator = torch.Generator().manual_seed(seed)
    best, best_score, mean, history = cross_entropy_search(
        score, start, std, iterations, population, elites, generator
    )
    return {"linear_gains": best.tolist(), "tracking_reward": best_score,
            "mean_gains": mean.tolist(), "history": history}  # fmt: skip


if TYPE_CHECKING:  # the type checker holds the learner to its kind's contract (learner.py)
    _contract: type[Learner] = Consensus
