"""What the reproduction runs: the paper's grid, its presets, and the paper's numbers.

Pure data and small functions; nothing here imports the training code, so the report and the
figures can be redrawn from run folders alone.
"""

from __future__ import annotations

from dataclasses import dataclass

from mad3pg.algorithms.catalogue import DDPG, LABELS, family
from mad3pg.algorithms.catalogue import preset_method as method_name

METHODS = ("mad3pg", "maddpg", "ddpg", "ppo", "dqn")  # the paper's five, in its order
# the rows every table gets (ours): the consensus law, and the full-information planner above it
YARDSTICKS = ("consensus", "mpc")
__all__ = ["LABELS", "method_name"]  # the catalogue's; LABELS is live (later methods too)
REWARDS = {"shared": "Dec-POMDP", "private": "POSG"}  # Table 3's two columns
TABLE3_GRAPH = "paper-n3"
TABLE4_GRAPHS = ("paper-n5-a1", "paper-n5-a2", "paper-n5-a3", "paper-n5-a4")
TABLES = ("table3", "table4")

# the paper's single-run numbers
PAPER_TABLE3 = {  # method -> {reward: (tracking reward, training seconds)}
    "mad3pg": {"shared": (-0.061, 5532), "private": (-0.013, 5177)},
    "maddpg": {"shared": (-0.046, 6054), "private": (-0.032, 5692)},
    "ddpg": {"shared": (-0.165, 5732), "private": (-0.047, 5381)},
    "ppo": {"shared": (-0.166, 6283), "private": (-0.166, 6198)},
    "dqn": {"shared": (-0.125, 5907), "private": (-0.105, 5578)},
}
PAPER_TABLE4 = {  # method -> (E(r), D(r)), N = 5 (the paper gives one pair per method)
    "mad3pg": (-1.17e-2, 2.11e-6),
    "maddpg": (-1.94e-2, 4.23e-5),
    "ddpg": (-1.93e-2, 4.63e-6),
    "ppo": (-1.53e-1, 1.30e-3),
    "dqn": (-1.60e-1, 3.55e-3),
}


def learns(method: str) -> bool:
    """Whether a table row's method trains: the yardsticks do not."""
    return method not in YARDSTICKS


@dataclass(frozen=True)
class RunSpec:
    """One run of the grid; ``name`` is its folder under ``DIR/runs``. ``preset``: a named
    learner preset (``mad3pg.algorithms.presets``) on top of the algorithm's defaults."""

    algo: str
    graph: str
    reward: str
    seed: int
    preset: str | None = None

    @property
    def method(self) -> str:
        return method_name(self.algo, self.preset)

    @property
    def name(self) -> str:
        return f"{self.graph}__{self.reward}__{self.method}__seed{self.seed}"


@dataclass(frozen=True)
class Preset:
    """A reduced grid with its own budget."""

    description: str
    tables: tuple[str, ...]
    rewards: tuple[str, ...]  # Table 3's columns
    graphs: tuple[str, ...]  # Table 4's graphs
    seeds: int
    episodes: int
    table4_methods: tuple[str, ...] = METHODS
    table3_methods: tuple[str, ...] = METHODS
    learner_preset: str | None = None  # every learning run with these learner settings
    evaluation_episodes: int | None = None  # periodic and final; None: the runs' own (100, 1000)


FULL_GRID = Preset(
    "the paper's whole grid", TABLES, tuple(REWARDS), TABLE4_GRAPHS, seeds=3, episodes=25_000
)
PRESETS = {
    "quick": Preset(
        "the paper's 25,000 episodes per run, one seed, on a cut grid: Table 3's POSG column "
        "(all five methods) and, for Fig. 7 and a glimpse of Table 4, MAD3PG on graph A1",
        tables=TABLES,
        rewards=("private",),
        graphs=("paper-n5-a1",),
        seeds=1,
        episodes=25_000,
        table4_methods=("mad3pg",),
    ),
    "tiny": Preset(
        "a smoke test of the whole pipeline (seconds; no real learning)",
        tables=TABLES,
        rewards=("private",),
        graphs=("paper-n5-a1",),
        seeds=1,
        episodes=100,
        evaluation_episodes=20,
    ),
    "tuned": Preset(
        "the DDPG family with the learner preset tuned (mad3pg train --preset tuned), beside "
        "the faithful runs: Table 3's POSG column and Table 4, 5 seeds, 25,000 episodes",
        tables=TABLES,
        rewards=("private",),
        graphs=TABLE4_GRAPHS,
        seeds=5,
        episodes=25_000,
        table4_methods=family(DDPG),
        table3_methods=family(DDPG),
        learner_preset="tuned",
    ),
}


def grid(
    tables: tuple[str, ...],
    seeds: int,
    rewards: tuple[str, ...] = tuple(REWARDS),
    graphs: tuple[str, ...] = TABLE4_GRAPHS,
    table4_methods: tuple[str, ...] = METHODS,
    table3_methods: tuple[str, ...] = METHODS,
    learner_preset: str | None = None,
) -> list[RunSpec]:
    """Every run of the chosen tables: the methods with ``seeds`` seeds each (with the learner
    preset, if given), and each yardstick once per cell (neither learns: its evaluation is
    the same for every seed). Table 4 trains on the private (POSG) reward. Runs shared by
    two tables appear once."""
    for table in tables:
        if table not in TABLES:
            raise ValueError(f"unknown table {table!r}; choose from {', '.join(TABLES)}")
    cells = []
    if "table3" in tables:
        cells += [(TABLE3_GRAPH, reward, table3_methods) for reward in rewards]
    if "table4" in tables:
        cells += [(graph, "private", table4_methods) for graph in graphs]
    specs = []
    for graph, reward, methods in cells:
        specs += [
            RunSpec(a, graph, reward, s, learner_preset) for s in range(seeds) for a in methods
        ]
        specs += [RunSpec(yardstick, graph, reward, 0) for yardstick in YARDSTICKS]
    return list(dict.fromkeys(specs))
