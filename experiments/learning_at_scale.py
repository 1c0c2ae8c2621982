"""Learning at scale and across graphs (issue 29): shared-parameter learners against the
consensus law and the full-information MPC, from N = 3 to N = 100.

    python experiments/learning_at_scale.py [--jobs 2] [--runs runs/learning_at_scale]
                                            [--only NAME ...] [--report-only]
                                            [--no-report] [--best-snapshots]

The cells (POSG, each run an ordinary ``mad3pg train`` run in ``RUNS/NAME``, one CPU thread,
``jobs`` at a time, runs already begun first, then in the order of ``priority``):

- the yardsticks on every graph: a random policy (evaluated, nothing trained), the consensus
  law (its default gains), the law with gains tuned for the graph (``tuned_gains``), the law
  that also answers its observed neighbours' contact force with (K_p, K_d, c) tuned for the
  graph (``consensus-contacts``) and the MPC (their own short budgets; the MPC's evaluation
  at N ≥ 50 on the first 200 evaluation starts, since a plan there costs seconds per step);
- shared MAD3PG (``--share-params --preset tuned``) and shared PPO (``--share-params``, its
  defaults), seeds 0-2, with ``episodes(run)``: 25,000 (the paper's) up to N = 20, and
  10,000 from N = 50 (PPO: 5,000), where a transition holds 50-100 agents' experience;
  there the DDPG family updates once per ``LARGE_UPDATE_EVERY`` = 40 transitions instead of
  100, so that it makes as many updates (of 1024 agent-transitions) as at N ≤ 20
  (``update_options``; its first runs at 100, ``shared-mad3pg-u100``, kept as their own row);
- the same two with ``--residual-law`` (a learned correction to the consensus law, started
  at the law; settings in ``METHODS``), seed 0, and residual PPO started at the law
  retuned for the graph (``--law-gain-p/-d``), with PPO's usual and with less exploration
  noise, seed 0 on grid-5x10, and the quiet one (seeds 0-2 on the undirected graphs) also
  started at the law that answers the contacts (seed 0);
- the per-agent MAD3PG and PPO where N ≤ 20, read from the committed records of
  ``results/scaling`` and ``results/reproduction`` (not run again);
- probes of shared MAD3PG's trouble on the undirected graphs, seed 0 on a few graphs each:
  TD3's twin critics and delay, a slower actor, the neighbourhood actor
  (``--neighbourhood-actor``), and shared PPO on the neighbourhood reward.

Each learner run's best snapshot on 200 held-out starts (``mad3pg evaluate --best-snapshot``)
is kept beside its final policy (``best_snapshot.json``, and the policy, ``best_actor.pt``;
``--best-snapshots`` fills them in for finished runs whose folders are on this machine).

As each run finishes, a compact record goes to ``results/learning_at_scale/runs/NAME/``
(``eval.json``, ``config.json``, ``evaluations.csv``, the binned curve, the final actor):
a run with a record counts as done, so the study resumes from the repository alone.
``results/learning_at_scale.md`` is drawn from the records, as each run finishes and at the
end; with ``--no-report`` never (drivers in several frozen worktrees, whose records are
gathered into one checkout and tabulated there with ``--report-only``).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

from mad3pg.algorithms.consensus import (
    TUNING_CONTACT_COMPENSATIONS,
    TUNING_GAINS_D,
    TUNING_GAINS_P,
)
from mad3pg.files import read_table
from mad3pg.reproduce.aggregate import mean_ci
from mad3pg.training.records import write_policy_file
from mad3pg.training.studies import (
    cli,
    park,
    run_all,
    run_cli,
    train_to_end,
    unpark,
    write_record,
)

ROOT = Path(__file__).parents[1]
RESULTS = ROOT / "results" / "learning_at_scale"
RECORDS = RESULTS / "runs"
PARKED = RESULTS / "parked"  # NAME.tar.gz: an unfinished run's state, until it finishes
REPORT = ROOT / "results" / "learning_at_scale.md"
GRAPHS = ("paper-n3", "paper-n5-a1", "tree-10", "chain-20", "grid-4x5", "grid-5x10",
          "geometric-50", "grid-10x10", "geometric-100")  # fmt: skip
AGENTS = {"paper-n3": 3, "paper-n5-a1": 5, "tree-10": 10, "chain-20": 20, "grid-4x5": 20,
          "grid-5x10": 50, "geometric-50": 50, "grid-10x10": 100, "geometric-100": 100}  # fmt: skip
KAPPA_GRAPHS = ("chain-20", "grid-4x5")  # the K sweep: shared MAD3PG with --critic-hops K
HOPS = {"shared-mad3pg-k0": "0", "shared-mad3pg-k2": "2", "shared-mad3pg-k4": "4",
        "shared-mad3pg-kall": "all"}  # K = 1 is shared-mad3pg itself  # fmt: skip
# the graphs where the retuned law gains 13-20% (elsewhere 0-1%): the residual learners' ground
UNDIRECTED = ("grid-4x5", "grid-5x10", "geometric-50", "grid-10x10", "geometric-100")
TRANSFER_SOURCES = ("tree-10", "grid-5x10")  # shared policies evaluated zero-shot everywhere
BEST_TRANSFER_TARGETS = ("grid-10x10", "geometric-100")  # the best snapshots' transfers
TRANSFER_METHODS = (
    "shared-mad3pg",
    "shared-mad3pg-u100",
    "shared-mad3pg-neighbourhood",
    "shared-ppo",
    "residual-ppo-tuned-law-quiet",  # the law's gains tuned for the source travel with it
)
# learned rows beside the learners: the CEM-trained linear laws (``linear_laws.py``), plain
# and with the gain on the observed contacts (``--contacts``)
LINEAR_LAWS = {"linear-law": ROOT / "results" / "linear_laws.json",
               "linear-law-contacts": ROOT / "results" / "linear_laws_contacts.json"}  # fmt: skip
HOPS_BENCHMARK = ROOT / "benchmarks" / "results" / "critic_hops.json"  # its ms/update
NEXT_SHOWN = 12  # of the runs still to do, the report names the next ones
LARGE = 50  # from this N on: fewer episodes, and the MPC on 200 starts
# from N = LARGE, the DDPG family's transitions per update: 10,000 episodes then make about
# 24,000 updates, as 25,000 episodes make at the default 100. At 100 (9,000 updates), shared
# MAD3PG's critic loss was still falling at the end on grid-10x10 (0.029, chain-20's 0.0027)
LARGE_UPDATE_EVERY = 40


# PPO's episodes from N = LARGE: every shared PPO curve up to N = 20 came within 5% of its
# best by episode 3,000 (the report's budget table); 10,000 at N = 50 were hours of CPU
LARGE_PPO_EPISODES = 5_000
# the contact-law residual's episodes at N = 100 (an episode costs twice N = 50's): on
# grid-5x10 and geometric-50 its periodic evaluation at episode 1,000 was within 0.3% of its
# best one (at 5,000 and at 1,000): it learns little past its start, and that little early
CONTACT_RESIDUAL_EPISODES_AT_100 = 2_000
PPO_CHECKPOINT_EVERY = 1_000  # episodes; the DDPG family's keep the default 5,000 (replay)


TUNING_STARTS = 200  # training starts (seed 0), not the evaluation ones


def tuned_gains(graph: str, contacts: bool = False) -> dict:
    """The best (K_p, K_d) of the consensus law on ``graph`` over the tuning grid
    (``TUNING_GAINS_P`` × ``TUNING_GAINS_D``, ``mad3pg tune-law``'s defaults), on
    ``TUNING_STARTS`` training starts, with the grid's results; with ``contacts``, the best
    (K_p, K_d, c) of the law with ``contact_compensation`` c over
    ``TUNING_CONTACT_COMPENSATIONS``."""
    import torch

    from mad3pg.algorithms.consensus import tune_gains
    from mad3pg.env.tracking import TrackingConfig
    from mad3pg.topology import resolve_topology

    torch.set_num_threads(1)
    searched = TUNING_CONTACT_COMPENSATIONS if contacts else ()
    return tune_gains(resolve_topology(graph), TrackingConfig(), TUNING_STARTS, 0,
                      TUNING_GAINS_P, TUNING_GAINS_D, searched)  # fmt: skip


@dataclass(frozen=True)
class Method:
    name: str
    options: tuple[str, ...]  # train's options beyond the graph, seed and output
    seeds: tuple[int, ...] = (0,)
    cost: float = 1.0  # relative, for the order of the runs
    graphs: tuple[str, ...] = GRAPHS
    episodes_at_100: int | None = None  # a shorter budget at N = 100 than ``episodes`` gives
    episodes_from_large: int | None = None  # and from N = LARGE


METHODS_CONSENSUS = ("--algo", "consensus", "--episodes", "1000", "--eval-every", "0")
METHODS = {
    "random": Method("random", (), cost=0.01),
    "consensus": Method("consensus", METHODS_CONSENSUS, cost=0.02),
    # the same law with its two gains chosen for this graph (``tuned_gains``): how much of
    # the margin to the MPC a retuning alone takes
    "consensus-tuned": Method("consensus-tuned", METHODS_CONSENSUS, cost=0.05),
    # and with (K_p, K_d, c) chosen for the graph, c its answer to the contact force of its
    # observed neighbours (``consensus.contact_cancelling``): on the undirected graphs the
    # MPC's margin is mostly its contact model (``information_ceiling.py``)
    "consensus-contacts": Method("consensus-contacts", METHODS_CONSENSUS, cost=0.1),
    "mpc": Method("mpc", ("--algo", "mpc", "--eval-every", "0"), cost=0.3),
    "shared-mad3pg": Method(
        "shared-mad3pg",
        ("--algo", "mad3pg", "--share-params", "--preset", "tuned"),
        seeds=(0, 1, 2),
    ),  # fmt: skip
    "shared-ppo": Method("shared-ppo", ("--algo", "ppo", "--share-params"), (0, 1, 2), 1.5),
    # --residual-law: a learned correction to the consensus law, started at the law. The
    # settings are from 5,000-episode probes on paper-n3: the tuned preset's random start and
    # actor lr 1e-3 first drove the law down to -0.0090; TD3's twin critics and delayed,
    # smoothed actor steps at lr 1e-4 after 2,000 critic-only updates dipped to -0.0053 and
    # recovered; PPO's σ = 1 start would bury the law in noise, so σ = 0.2.
    "residual-mad3pg": Method(
        "residual-mad3pg",
        tuple(
            "--algo mad3pg --share-params --residual-law --lr-actor 1e-4 --lr-critic 1e-3 "
            "--critic-layer-norm --learning-starts 6400 --critic-warmup 2000 --actor-reg 0.01 "
            "--twin-critics --policy-delay 2 --target-noise 0.2".split()
        ),
    ),
    # one seed each: on the undirected graphs the quiet residual on the retuned law (below,
    # 3 seeds) supersedes them, and on the directed ones they kept the law to within 0.1%
    # (paper-n3, A1); their seeds 1-2 were 36 runs of up to 2 hours each (grid-4x5's PPO)
    "residual-ppo": Method(
        "residual-ppo",
        tuple("--algo ppo --share-params --residual-law --log-std-init -1.6".split()),
        cost=1.5,
    ),
}
METHODS.update({
    name: Method(name, (*METHODS["shared-mad3pg"].options, "--critic-hops", hops), (0, 1, 2),
                 graphs=KAPPA_GRAPHS)
    for name, hops in HOPS.items()
})  # fmt: skip
# shared MAD3PG's first large-N runs, at the default update rate: evidence for the rule
METHODS["shared-mad3pg-u100"] = Method(
    "shared-mad3pg-u100", (*METHODS["shared-mad3pg"].options, "--update-every", "100"),
    graphs=("grid-5x10", "grid-10x10"),
)  # fmt: skip
# a probe of the grids' instability (their periodic evaluations swing between 0.8 and 3.6×
# the law): the tuned preset plus TD3's twin critics, delayed actor and smoothed targets
METHODS["shared-mad3pg-td3"] = Method(
    "shared-mad3pg-td3",
    (*METHODS["shared-mad3pg"].options, "--twin-critics", "--policy-delay", "2",
     "--target-noise", "0.2"),
    graphs=("grid-4x5", "grid-5x10", "geometric-50", "grid-10x10"),
)  # fmt: skip
# the other probe: the tuned preset with a 10× slower actor (its best snapshots at N = 50 were
# from episode 3,000 of 10,000: the actor drifts away from its best policy)
METHODS["shared-mad3pg-slow-actor"] = Method(
    "shared-mad3pg-slow-actor", (*METHODS["shared-mad3pg"].options, "--lr-actor", "1e-4"),
    graphs=("grid-5x10",),
)  # fmt: skip
# the third: each agent's action ascends every critic that reads it, not its own alone
# (``neighbourhood_actor``): on grid-5x10 the learners' followers trail the target (final
# distances 1.6-4.9 against the law's 1.1), and a follower's private reward does not pay for
# what its lag costs the agents that observe it. Seed 0 on grid-5x10, geometric-50 and
# grid-10x10 it ended at 1.14, 1.28 and 1.16 × the law against 1.52, 2.15 and 1.65 for
# the tuned preset alone (and TD3's 1.17 and 1.59), so it is run on every graph, 3 seeds
METHODS["shared-mad3pg-neighbourhood"] = Method(
    "shared-mad3pg-neighbourhood", (*METHODS["shared-mad3pg"].options, "--neighbourhood-actor"),
    seeds=(0, 1, 2),
)  # fmt: skip
METHODS["shared-mad3pg-neighbourhood-td3"] = Method(
    "shared-mad3pg-neighbourhood-td3",
    (*METHODS["shared-mad3pg-td3"].options, "--neighbourhood-actor"), graphs=("grid-5x10",),
)  # fmt: skip
# and its PPO counterpart: each agent trained on its own and its observers' rewards
METHODS["shared-ppo-neighbourhood"] = Method(
    "shared-ppo-neighbourhood", (*METHODS["shared-ppo"].options, "--reward", "neighbourhood"),
    graphs=("grid-5x10",), cost=1.5,
)  # fmt: skip
# residual PPO started at the law retuned for the graph (``--law-gain-p/-d`` from its
# consensus-tuned record): from the default law it ended 12% and 6% past the law on grid-4x5
# and grid-5x10 (seed 0), short of the retuned law's 20% and 16%. Does learning add to it?
METHODS["residual-ppo-tuned-law"] = Method(
    "residual-ppo-tuned-law", METHODS["residual-ppo"].options, graphs=("grid-5x10",), cost=1.5
)  # fmt: skip
# the same with less exploration noise (σ 0.1, no entropy bonus, so σ is free to shrink):
# under σ ≈ 0.28 the first one ties the tuned law and without noise it loses 6%
# (``exploration_noise.py``): PPO improved the noisy game, not the policy it is scored on
METHODS["residual-ppo-tuned-law-quiet"] = Method(
    "residual-ppo-tuned-law-quiet",
    tuple("--algo ppo --share-params --residual-law --log-std-init -2.3 --entropy-coef 0".split()),
    graphs=UNDIRECTED, seeds=(0, 1, 2), cost=1.5,  # the first RL policy past the tuned law
)  # fmt: skip
# residual PPO whose agents first exchange 3 rounds of learned messages along the links
# (``--message-rounds``), on the directed graphs where the hand-made law with its neighbours'
# actions of the same step is 4-10% past the law and nothing local gets more than 4%
# (information_ceiling.md): does a learned channel find that?
METHODS["residual-ppo-messages"] = Method(
    "residual-ppo-messages", (*METHODS["residual-ppo"].options, "--message-rounds", "3"),
    graphs=("paper-n5-a1", "tree-10", "chain-20"), cost=2.0,
)  # fmt: skip
# plain shared PPO without the entropy bonus: with it, σ fell only from 1 to 0.56 in 5,000
# episodes on grid-5x10, and the residual runs show what that noise costs a policy scored
# without noise
METHODS["shared-ppo-quiet"] = Method(
    "shared-ppo-quiet", (*METHODS["shared-ppo"].options, "--entropy-coef", "0"),
    graphs=("grid-5x10",), cost=1.5,
)  # fmt: skip
# the same, started at the law that also answers the contacts (``consensus-contacts``)
METHODS["residual-ppo-contact-law-quiet"] = Method(
    "residual-ppo-contact-law-quiet", METHODS["residual-ppo-tuned-law-quiet"].options,
    graphs=UNDIRECTED, cost=1.5, episodes_at_100=CONTACT_RESIDUAL_EPISODES_AT_100,
)  # fmt: skip
# the same, started at the linear local law answering the contacts that ``linear_laws.py
# --contacts`` found for the graph (``--law-linear-gains``); the budget of the contact-law
# residual at N = 100, from N = LARGE on: that one's curves told where this one's learning is
METHODS["residual-ppo-linear-contact-law-quiet"] = Method(
    "residual-ppo-linear-contact-law-quiet", METHODS["residual-ppo-tuned-law-quiet"].options,
    graphs=UNDIRECTED, cost=1.5, episodes_from_large=CONTACT_RESIDUAL_EPISODES_AT_100,
)  # fmt: skip
# the residual learners started at a law chosen for the graph: the yardstick whose record
# holds that law's gains (a yardstick run), or whose search found them (a linear law)
LAW_STARTS = {"residual-ppo-tuned-law": "consensus-tuned",
              "residual-ppo-tuned-law-quiet": "consensus-tuned",
              "residual-ppo-contact-law-quiet": "consensus-contacts"}  # fmt: skip
LINEAR_STARTS = {"residual-ppo-linear-contact-law-quiet": "linear-law-contacts"}
# the learners and the best one found (the quiet residual): their seeds come before
# the probes', whose seeds 1-2 (the neighbourhood actor's) come last
CORE = ("shared-mad3pg", "shared-ppo", *HOPS, "residual-ppo-tuned-law-quiet")
# the learners and graphs, 3 seeds each (grid-4x5 is in its K sweep alone)
ASKED = ("shared-mad3pg", "shared-ppo")
ASKED_GRAPHS = tuple(g for g in GRAPHS if g != "grid-4x5")
# trained for episodes(run)
LEARNERS = ("shared-mad3pg", "shared-ppo", "residual-mad3pg", "residual-ppo", *HOPS,
            "shared-mad3pg-u100", "shared-mad3pg-td3", "shared-mad3pg-slow-actor",
            "shared-mad3pg-neighbourhood", "shared-mad3pg-neighbourhood-td3",
            "shared-ppo-neighbourhood", "shared-ppo-quiet", *LAW_STARTS,
            *LINEAR_STARTS, "residual-ppo-messages")  # fmt: skip
# the committed per-agent runs this study reads (graph, method) -> record folders
TUNED = "results/reproduction/runs/{}__private__mad3pg-tuned__seed{}"
PER_AGENT = {
    **{
        (g, "mad3pg-tuned"): [TUNED.format(g, s) for s in range(5)]
        for g in ("paper-n3", "paper-n5-a1")
    },  # fmt: skip
    ("paper-n3", "mad3pg"): [f"results/scaling/runs/paper-n3__mad3pg__s{s}" for s in range(5)],
    ("paper-n3", "ppo"): ["results/scaling/runs/paper-n3__ppo__s0"],
    ("paper-n5-a1", "mad3pg"): [
        f"results/reproduction/runs/paper-n5-a1__private__mad3pg__seed{s}" for s in range(5)
    ],  # fmt: skip
    ("paper-n5-a1", "ppo"): [
        f"results/reproduction/runs/paper-n5-a1__private__ppo__seed{s}" for s in range(5)
    ],  # fmt: skip
    **{
        (g, a): [f"results/scaling/runs/{g}__{a}__s{s}" for s in range(3 if a == "mad3pg" else 1)]
        for g in ("tree-10", "chain-20")
        for a in ("mad3pg", "ppo")
    },  # fmt: skip
}


@dataclass(frozen=True)
class Run:
    graph: str
    method: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.graph}__{self.method}__s{self.seed}"


def study() -> list[Run]:
    return [Run(g, m, s) for g in GRAPHS for m, method in METHODS.items() for s in method.seeds
            if g in method.graphs]  # fmt: skip


def asked(run: Run) -> bool:
    """A cell the issue asks for with 3 seeds: its two learners on its graphs, and the K
    sweep (shared MAD3PG is its K = 1)."""
    kappa = run.graph in KAPPA_GRAPHS and run.method in (*HOPS, "shared-mad3pg")
    return kappa or (run.method in ASKED and run.graph in ASKED_GRAPHS)


def priority(run: Run) -> tuple:
    """Every graph's yardsticks first, then the cells the issue asks for (``asked``), seed 0
    and then seeds 1-2, then the other ``CORE`` cells (the best learner's seeds, shared PPO
    on grid-4x5), then the probes (seed 0 first); within each, small graphs first and the K
    sweep after the main cells of a seed, so an interrupted study has answered as much as it
    could."""
    core = run.method in CORE
    tier = (0 if run.method not in LEARNERS else 1 if asked(run) and run.seed == 0
            else 2 if asked(run) else 3 if core else 4)  # fmt: skip
    return (tier, run.seed, run.method in HOPS, AGENTS[run.graph], METHODS[run.method].cost)


def transfer_starts(target: str) -> int:
    """How many evaluation starts a transfer to ``target`` is scored on."""
    return 200 if AGENTS[target] >= LARGE else 1000


def transfer(method: str, source: str, seed: int, target: str, best: bool = False) -> dict | None:
    """A shared policy (``method``) trained on ``source`` evaluated zero-shot on ``target``
    (its record's final actor, or with ``best`` its best snapshot; the run's other options;
    1000 starts, 200 at N ≥ 50); cached in ``RESULTS/transfer``. None while the source run's
    record has no such policy."""
    record = RECORDS / f"{source}__{method}__s{seed}"  # config.json and actor.pt
    policy = record / ("best_actor.pt" if best else "actor.pt")
    name = f"{record.name}{'__best' if best else ''}__on__{target}.json"
    out = RECORDS.parent / "transfer" / name
    if not out.exists() and policy.exists():
        command = [cli(), "evaluate", str(policy if best else record), "--topology", target,
                   "--episodes", str(transfer_starts(target)), "--out", str(out)]  # fmt: skip
        run_cli(command, f"transfer {name.removesuffix('.json')}")
    return json.loads(out.read_text()) if out.exists() else None


def algo(run: Run) -> str | None:
    options = METHODS[run.method].options
    return options[options.index("--algo") + 1] if "--algo" in options else None


def episodes(run: Run) -> int:
    method = METHODS[run.method]
    if method.episodes_at_100 and AGENTS[run.graph] >= 100:
        return method.episodes_at_100
    if method.episodes_from_large and AGENTS[run.graph] >= LARGE:
        return method.episodes_from_large
    if AGENTS[run.graph] < LARGE:
        return 25_000
    return LARGE_PPO_EPISODES if algo(run) == "ppo" else 10_000


def update_options(run: Run) -> list[str]:
    """``--update-every LARGE_UPDATE_EVERY`` for a DDPG-family learner from N = LARGE, unless
    its method sets the rate itself."""
    options = METHODS[run.method].options
    if algo(run) == "mad3pg" and AGENTS[run.graph] >= LARGE and "--update-every" not in options:
        return ["--update-every", str(LARGE_UPDATE_EVERY)]
    return []


def tuned_law_gains(graph: str, law: str = "consensus-tuned") -> dict:
    """The gains of the graph's ``law`` (a tuned one), from its record (its run comes first)."""
    path = RECORDS / f"{graph}__{law}__s0" / "gains.json"
    if not path.exists():
        raise RuntimeError(f"{path} is missing: run {graph}__{law}__s0 first")
    return json.loads(path.read_text())


def linear_saved(law: str) -> dict:
    """``linear_laws.py``'s saved file for ``law`` (empty before its first search)."""
    path = LINEAR_LAWS[law]
    return json.loads(path.read_text()) if path.exists() else {}


def linear_searches(law: str) -> dict[str, dict]:
    """``linear_laws.py``'s searches for ``law`` by graph (none before its first)."""
    return linear_saved(law).get("searches", {})


def linear_law_gains(graph: str, law: str) -> list[float]:
    """The best gains ``linear_laws.py``'s search for ``law`` found on ``graph``."""
    searches = linear_searches(law)
    if graph not in searches:
        raise RuntimeError(f"{LINEAR_LAWS[law]} has no search on {graph}: run linear_laws.py "
                           "for it first")  # fmt: skip
    return searches[graph]["best_gains"]


def train_command(run: Run, folder: Path, gains: dict | None = None) -> list[str]:
    method = METHODS[run.method]
    reward = [] if "--reward" in method.options else ["--reward", "private"]  # POSG
    command = [cli(), "train", *method.options, "--topology", run.graph, "--seed",
               str(run.seed), *reward]  # fmt: skip
    if run.method in LEARNERS:
        command += ["--episodes", str(episodes(run)), *update_options(run)]
    if algo(run) == "ppo":  # its checkpoint holds no replay: small, so often (N = 100 takes hours)
        command += ["--checkpoint-every", str(PPO_CHECKPOINT_EVERY)]
    if gains:
        command += ["--gain-p", str(gains["gain_p"]), "--gain-d", str(gains["gain_d"])]
        if "contact_compensation" in gains:
            command += ["--contact-compensation", str(gains["contact_compensation"])]
    if run.method in LINEAR_STARTS:
        linear = linear_law_gains(run.graph, LINEAR_STARTS[run.method])
        # one token: a list led by a negative gain would read as a flag
        command += ["--law-linear-gains=" + ",".join(str(g) for g in linear)]
    if run.method in LAW_STARTS:
        tuned = tuned_law_gains(run.graph, LAW_STARTS[run.method])
        command += ["--law-gain-p", str(tuned["gain_p"]), "--law-gain-d", str(tuned["gain_d"])]
        if "contact_compensation" in tuned:
            command += ["--law-contact-compensation", str(tuned["contact_compensation"])]
    if run.method == "mpc" and AGENTS[run.graph] >= LARGE:
        command += ["--episodes", "50", "--num-envs", "50", "--final-eval-episodes", "200"]
    return [*command, "--out", str(folder)]


def execute(run: Run, runs: Path) -> None:
    """Train (or resume) the run, or evaluate the random policy, then write its record."""
    folder = runs / run.name
    if run.method == "random":
        write_random_record(run)
    else:
        gains: dict = {}  # the tuned law's search, made only when the run starts

        def fresh_command() -> list[str]:
            if run.method in ("consensus-tuned", "consensus-contacts"):
                gains.update(tuned_gains(run.graph, contacts=run.method == "consensus-contacts"))
            return train_command(run, folder, gains or None)

        if unpark(parked(run.name), folder):
            print(f"{run.name}: resumed from {parked(run.name).relative_to(ROOT)}", flush=True)
        train_to_end(folder, fresh_command)
        if gains:  # the search behind the tuned law's gains, for the record
            (folder / "gains.json").write_text(json.dumps(gains) + "\n")
        write_record(folder, RECORDS / run.name, extra=("gains.json",))
        if run.method in LEARNERS:
            best_snapshot(run, runs)
        parked(run.name).unlink(missing_ok=True)  # the record replaces it
    print(f"{run.name}: done", flush=True)


def parked(name: str) -> Path:
    return PARKED / f"{name}.tar.gz"


def best_snapshot(run: Run, runs: Path) -> None:
    """Into the record: ``best_snapshot.json``, the run's snapshot that scores best on
    ``TUNING_STARTS`` held-out starts, evaluated on its evaluation starts (``mad3pg evaluate
    --best-snapshot``), early stopping that uses no evaluation start; and that policy,
    ``best_actor.pt``, for transfers. Each only if the record lacks it and the run's snapshots
    (in ``runs``, from the run whose final evaluation the record holds) are on this machine."""
    out, folder = RECORDS / run.name / "best_snapshot.json", runs / run.name
    record, local = finished(run.name), folder / "eval.json"
    same = record is not None and local.exists() and json.loads(local.read_text()) == record
    if not (same and (folder / "policies").is_dir()):
        return
    if not out.exists():
        command = [cli(), "evaluate", str(folder), "--best-snapshot", str(TUNING_STARTS),
                   "--out", str(out)]  # fmt: skip
        run_cli(command, f"best snapshot of {run.name}")
    actor = out.with_name("best_actor.pt")
    if out.exists() and not actor.exists():
        episode = json.loads(out.read_text())["selection"]["best_episode"]
        write_policy_file(folder / "policies" / f"episode_{episode:06d}.pt", actor)


def chosen_snapshot(run: Run) -> dict | None:
    path = RECORDS / run.name / "best_snapshot.json"
    return json.loads(path.read_text()) if path.exists() else None


def chosen_snapshots(graph: str, method: str) -> list[tuple[dict, dict]]:
    """(final evaluation, best snapshot's) of each run of a method on a graph with a choice."""
    runs = (r for r in study() if (r.graph, r.method) == (graph, method))
    return [(finished(r.name), best) for r in runs if (best := chosen_snapshot(r))]


def write_random_record(run: Run) -> None:
    import torch

    from mad3pg.env.tracking import TrackingConfig
    from mad3pg.evaluation import evaluate_policy, random_policy
    from mad3pg.topology import resolve_topology

    torch.set_num_threads(1)
    count = 200 if AGENTS[run.graph] >= LARGE else 1000
    result = evaluate_policy(random_policy(torch.Generator().manual_seed(run.seed)),
                             resolve_topology(run.graph), TrackingConfig(), count,
                             1_000_000)  # fmt: skip
    record = RECORDS / run.name
    record.mkdir(parents=True, exist_ok=True)
    (record / "eval.json").write_text(json.dumps({**result, "wall_seconds": 0.0}) + "\n")


def finished(name: str) -> dict | None:
    path = RECORDS / name / "eval.json"
    return json.loads(path.read_text()) if path.exists() else None


def results_of(graph: str, method: str) -> list[dict]:
    """The eval.json of each finished run of a method on a graph (per-agent: committed)."""
    if method in METHODS:
        runs = [r for r in study() if (r.graph, r.method) == (graph, method)]
        return [e for r in runs if (e := finished(r.name))]
    if method in LINEAR_LAWS:  # experiments/linear_laws.py's search on this graph
        searches = linear_searches(method)
        if graph not in searches:
            return []
        found = searches[graph]
        return [{"tracking_reward": found["best_eval"], "wall_seconds": found["wall_seconds"]}]
    paths = [ROOT / p / "eval.json" for p in PER_AGENT.get((graph, method), [])]
    return [json.loads(p.read_text()) for p in paths if p.exists()]


# -- the report -------------------------------------------------------------------------------
ROWS = ("random", "consensus", "consensus-tuned", "consensus-contacts", "linear-law",
        "linear-law-contacts", "mpc",
        "shared-mad3pg", "shared-mad3pg-u100", "shared-mad3pg-td3", "shared-mad3pg-slow-actor",
        "shared-mad3pg-neighbourhood", "shared-mad3pg-neighbourhood-td3", "shared-ppo",
        "shared-ppo-neighbourhood", "shared-ppo-quiet", "residual-mad3pg", "residual-ppo",
        "residual-ppo-tuned-law", "residual-ppo-tuned-law-quiet",
        "residual-ppo-contact-law-quiet", "residual-ppo-linear-contact-law-quiet",
        "residual-ppo-messages", "mad3pg-tuned", "mad3pg", "ppo")  # fmt: skip
LABELS = {"random": "random policy", "consensus": "consensus law",
          "consensus-tuned": "consensus law, gains tuned for the graph",
          "consensus-contacts": "consensus law answering the observed contacts, tuned for the "
          "graph",
          "linear-law": "linear local law, CEM-trained (`linear_laws.py`)",
          "linear-law-contacts": "linear local law answering the observed contacts, "
          "CEM-trained (`linear_laws.py --contacts`)",
          "mpc": "MPC (full information)",
          "shared-mad3pg": "MAD3PG, shared (tuned)",
          "shared-mad3pg-u100": "MAD3PG, shared (tuned), 1 update per 100 transitions",
          "shared-mad3pg-td3": "MAD3PG, shared (tuned), with TD3's twin critics and delay",
          "shared-mad3pg-slow-actor": "MAD3PG, shared (tuned), actor lr 1e-4",
          "shared-mad3pg-neighbourhood": "MAD3PG, shared (tuned), neighbourhood actor",
          "shared-mad3pg-neighbourhood-td3": "MAD3PG, shared (tuned), neighbourhood actor, TD3",
          "shared-ppo": "PPO, shared",
          "shared-ppo-neighbourhood": "PPO, shared, trained on the neighbourhood reward",
          "shared-ppo-quiet": "PPO, shared, no entropy bonus",
          "residual-mad3pg": "MAD3PG, shared, residual on the law",
          "residual-ppo": "PPO, shared, residual on the law",
          "residual-ppo-tuned-law": "PPO, shared, residual on the law tuned for the graph",
          "residual-ppo-tuned-law-quiet": "PPO, shared, residual on the tuned law, σ 0.1, "
          "no entropy bonus",
          "residual-ppo-contact-law-quiet": "PPO, shared, residual on the tuned law answering "
          "the contacts, σ 0.1, no entropy bonus",
          "residual-ppo-linear-contact-law-quiet": "PPO, shared, residual on the CEM-trained "
          "linear law answering the contacts, σ 0.1, no entropy bonus",
          "residual-ppo-messages": "PPO, shared, residual on the law, 3 rounds of learned "
          "messages a step",
          "mad3pg-tuned": "MAD3PG, per agent (tuned)", "mad3pg": "MAD3PG, per agent (faithful)",
          "ppo": "PPO, per agent"}  # fmt: skip
LABELS.update({name: f"MAD3PG, shared (tuned), K = {hops}" for name, hops in HOPS.items()})


def report() -> str:
    from mad3pg.reproduce.statistics import (
        interquartile_mean,
        margin_share,
        ratio_text,
        ratio_to_consensus,
    )

    lines = [
        "# Learning at scale and across graphs (issue 29)",
        "",
        "`python experiments/learning_at_scale.py` (records in `results/learning_at_scale/runs/`"
        "). POSG; tracking reward on the env's evaluation starts (1000; 200 at N ≥ 50 for the "
        "random policy and the MPC), mean ± 95% t-interval over seeds, IQM over the seeds' "
        "episodes pooled; ÷ consensus: the mean over the consensus law's (below 1 is better); "
        "share: (R − R_consensus) / (R_MPC − R_consensus), at N ≥ 50 with R_MPC over its 200 "
        "starts and the others over 1000 (the linear laws' reports also give it paired on the "
        "MPC's starts, with an interval). Shared MAD3PG: "
        "`--share-params --preset tuned`, 25,000 episodes up to N = 20 and 10,000 from N = 50 "
        f"({LARGE_PPO_EPISODES:,} for PPO, whose curves level off by 3,000 episodes; "
        f"{CONTACT_RESIDUAL_EPISODES_AT_100:,} at N = 100 for the residual on the law answering "
        "the contacts, whose curves at N = 50 were within 0.3% of their best by episode 1,000, "
        "and from N = 50 for the residual on the CEM-trained law answering them), "
        f"where the MAD3PG rows update once per {LARGE_UPDATE_EVERY} transitions instead of "
        "100 (as many updates as 25,000 episodes make; the row '1 update per 100 "
        "transitions' is the first runs, at 100); "
        "the residual rows add `--residual-law` (the actor a correction to the consensus law, "
        "started at the law), with TD3's twin critics and slow actor for MAD3PG and σ = 0.2 "
        "for PPO (the script's `METHODS`). "
        "The per-agent rows are the committed runs of `results/scaling.md` and the "
        "reproduction (faithful defaults, and `--preset tuned` where it ran). The tuned law: "
        "the law's two gains chosen on 200 training starts for the graph (its wall time leaves "
        "the search out; the gains are in its record's `gains.json`); the law answering the "
        "observed contacts: `--contact-compensation c` (the action that cancels the contact "
        "force of the neighbours an agent observes) with (K_p, K_d, c) chosen the same way, "
        f"c over {TUNING_CONTACT_COMPENSATIONS}; the linear local law: "
        "seven gains found by a cross-entropy search on training starts "
        "([linear_laws.md](linear_laws.md); its wall time is the search's), and answering "
        "the observed contacts: an eighth gain c on that action "
        "([linear_laws_contacts.md](linear_laws_contacts.md)). Wall times are of "
        "runs that shared the 2 cores with one or two others.",
        "",
        "| graph | N | method | seeds | tracking reward | IQM | ÷ consensus | share of margin "
        "| wall s per run |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for graph in GRAPHS:
        level = {y: mean_ci(e["tracking_reward"] for e in results_of(graph, y)).mean
                 for y in ("consensus", "mpc")}  # fmt: skip
        for method in ROWS:
            results = results_of(graph, method)
            if not results:
                continue
            reward = mean_ci(e["tracking_reward"] for e in results)
            pooled = [x for e in results for x in e.get("episode_rewards", [math.nan])]
            seconds = mean_ci(e.get("wall_seconds", math.nan) for e in results).mean
            share = margin_share(reward.mean, level["consensus"], level["mpc"])
            lines.append(
                f"| {graph} | {AGENTS[graph]} | {LABELS[method]} | {len(results)} | "
                f"{reward.format()} | {_reward(interquartile_mean(pooled))} | "
                f"{ratio_text(ratio_to_consensus(reward.mean, level['consensus']))} | "
                f"{ratio_text(share)} | {'–' if math.isnan(seconds) else f'{seconds:,.0f}'} |"
            )
    sections = (goals_section, early_stopping_section, transfer_section, best_transfer_section,
                kappa_section, budget_section)  # fmt: skip
    lines += [line for section in sections for line in section()]
    missing = [r for r in sorted(study(), key=priority) if not finished(r.name)]
    missing.sort(key=lambda r: not parked(r.name).exists())  # they resume first
    shown = ", ".join(r.name + (" (parked)" if parked(r.name).exists() else "")
                      for r in missing[:NEXT_SHOWN])  # fmt: skip
    shown += ", …" if len(missing) > NEXT_SHOWN else ""
    done = "Runs still to do: 0."
    if missing:
        done = (f"Runs still to do: {len(missing)}, {sum(map(asked, missing))} of them cells "
                "the issue asks for (its two learners on its graphs and the K sweep, 3 seeds "
                f"each); next: {shown}.")  # fmt: skip
    lines += ["", done, ""]
    lines += [
        "Figures: [learning_at_scale.png](learning_at_scale.png), tracking reward per graph; "
        "[learning_at_scale_curves.png](learning_at_scale_curves.png), each learner's "
        "periodic evaluations (the first 100 evaluation starts) against the law, the tuned "
        "law and the MPC on the same starts.",
        "",
    ]
    return "\n".join(lines)


RL_POLICIES = (*LEARNERS, "mad3pg-tuned", "mad3pg", "ppo")  # learned by RL, shared or not
LAW_COLUMNS = ("linear-law", "consensus-contacts", "linear-law-contacts")  # the goals' laws
YARDSTICKS = ("consensus", "mpc", *LAW_COLUMNS)  # the goals' measures
KAPPA_NAMES = {"shared-mad3pg-k0": "0", "shared-mad3pg": "1", "shared-mad3pg-k2": "2",
               "shared-mad3pg-k4": "4", "shared-mad3pg-kall": "all"}  # fmt: skip


def seed_means(graph: str, methods: tuple[str, ...]) -> dict[str, float]:
    """Each method's tracking reward on ``graph``, the mean over its finished seeds."""
    return {m: mean_ci(e["tracking_reward"] for e in found).mean
            for m in methods if (found := results_of(graph, m))}  # fmt: skip


def start_law(method: str) -> str | None:
    """The law a residual learner starts at (a yardstick's name); None for the others."""
    residual = method in METHODS and "--residual-law" in METHODS[method].options
    start = LAW_STARTS.get(method) or LINEAR_STARTS.get(method, "consensus")
    return start if residual else None


def paired_share(graph: str, method: str) -> tuple[float, float, float] | None:
    """``method``'s share of the law-to-MPC margin on the starts of the graph's MPC record,
    start by start against the law's record (each start's reward the mean over the method's
    seeds), with its 95% bootstrap interval over those starts; None where a record lacks the
    per-start rewards, holds fewer starts than the MPC's or was scored on other starts. The
    interval is the starts' noise only, not the seeds'."""
    from mad3pg.reproduce.statistics import paired_margin_share

    records = [results_of(graph, m) for m in (method, "consensus", "mpc")]
    found = [e for r in records for e in r]
    if not all(records) or not all("episode_rewards" in e for e in found):
        return None
    starts = min(len(e["episode_rewards"]) for e in records[2])
    if any(len(e["episode_rewards"]) < starts or e.get("seed") != found[0].get("seed")
           for e in found):  # fmt: skip
        return None
    per_start = [[sum(e["episode_rewards"][i] for e in r) / len(r) for i in range(starts)]
                 for r in records]  # fmt: skip
    return paired_margin_share(*per_start)


def goals_section() -> list[str]:
    """The issue's three goals, each read off the records: the best learned policy per graph
    against the law and the MPC, the transfer from grid-5x10 to grid-10x10, and where the
    reward stops improving with K."""
    from mad3pg.reproduce.statistics import margin_share, ratio_text

    lines = [
        "",
        "## The goals, measured",
        "",
        "**A learned distributed policy ≥ 10% past the consensus law on every graph (÷ "
        "consensus ≤ 0.90), and ≥ 90% of the law-to-MPC margin somewhere.** Per graph, the RL "
        "policy with the best mean over its seeds (one-seed probes included), and three laws "
        "beside it: the CEM-trained linear law, the law answering the observed contacts, and "
        "the CEM-trained linear law with a gain on the observed contacts. "
        "For a residual policy, how far learning took it past the law it starts at (its mean "
        "against that law's; the rest of its lead over the consensus law is the start's). "
        "Paired: its share on the MPC record's own starts (200 from N = 50), start by start "
        "against the law's, with a 95% bootstrap interval over those starts.",
        "",
        "| graph | best RL policy | seeds | ÷ consensus | share of margin | paired share (95%) "
        "| ≥ 10% past the law | past its start law | linear law ÷ consensus | its share "
        "| contact law ÷ consensus "
        "| its share | linear contact law ÷ consensus | its share |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    shares, passed, law_shares, paired = {}, [], {}, {}
    for graph in GRAPHS:
        means = seed_means(graph, (*RL_POLICIES, *YARDSTICKS, *dict.fromkeys(LAW_STARTS.values())))
        learned = {m: r for m, r in means.items() if m in RL_POLICIES}
        if not learned or "consensus" not in means or "mpc" not in means:
            continue
        method, reward = max(learned.items(), key=lambda pair: pair[1])
        law, mpc = means["consensus"], means["mpc"]
        shares[graph] = margin_share(reward, law, mpc)
        passed += [graph] if reward / law <= 0.9 else []
        laws = [means.get(m, math.nan) for m in LAW_COLUMNS]
        if "linear-law-contacts" in means:
            law_shares[graph] = margin_share(means["linear-law-contacts"], law, mpc)
        start = means.get(start_law(method) or "", math.nan)
        learned_past = "–" if math.isnan(start) else f"{100 * (1 - reward / start):+.2f}%"
        found = paired_share(graph, method)
        if found is not None and not math.isnan(found[0]):
            paired[graph] = found
        paired_text = "{:.2f} ({:.2f} to {:.2f})".format(*found) if graph in paired else "–"
        lines.append(
            f"| {graph} | {LABELS[method]} | {len(results_of(graph, method))} | "
            f"{reward / law:.2f} | {shares[graph]:.2f} | {paired_text} | "
            f"{'yes' if graph in passed else 'no'} | "
            f"{learned_past} | "
            + " | ".join(f"{ratio_text(r / law)} | {ratio_text(margin_share(r, law, mpc))}"
                         for r in laws) + " |"
        )  # fmt: skip
    if shares:
        top = max(shares, key=shares.get)
        lines += ["", f"≥ 10% past the law on {len(passed)} of {len(shares)} graphs "
                  f"({', '.join(passed) or 'none'}); the largest share of the margin an RL "
                  f"policy takes: {shares[top]:.2f} ({top}; the goal 0.90)."]  # fmt: skip
    if paired:
        top = max(paired, key=lambda graph: paired[graph][0])
        lines += ["", "Paired on the MPC's starts, the largest: {:.2f} ({:.2f} to {:.2f}; {})."
                  .format(*paired[top], top)]  # fmt: skip
    if law_shares:
        top = max(law_shares, key=law_shares.get)
        lines += ["", f"The largest share the CEM-trained linear law answering the contacts "
                  f"takes: {law_shares[top]:.2f} ({top})."]  # fmt: skip
    lines += transfer_goal_lines() + kappa_goal_lines()
    return [*lines, ""]


def transfer_goal_lines() -> list[str]:
    """Zero-shot from grid-5x10 against trained on grid-10x10, both on grid-10x10's first 200
    evaluation starts (the goal: within 10%)."""
    lines = []
    for method in TRANSFER_METHODS:
        cells = [transfer(method, "grid-5x10", s, "grid-10x10") for s in METHODS[method].seeds]
        moved = mean_ci(c["tracking_reward"] for c in cells if c)
        native = mean_reward("grid-10x10", method, first=transfer_starts("grid-10x10"))
        if moved.n and not math.isnan(native):
            ratio = moved.mean / native
            lines.append(
                f"| {LABELS[method]} | {moved.n} | {moved.mean:.4f} | {native:.4f} | "
                f"{ratio:.2f} | {'yes' if ratio <= 1.1 else 'no'} |"
            )
    header = [
        "",
        "**Zero-shot transfer: a policy trained on grid-5x10 within 10% of one trained on "
        "grid-10x10, evaluated there** (the first 200 evaluation starts; the mean over the "
        "source seeds and over the grid-10x10 seeds).",
        "",
        "| method | source seeds | from grid-5x10 | trained on grid-10x10 | ratio | within 10% |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    return header + lines + linear_transfer_lines() if lines else linear_transfer_lines()


def linear_transfer_lines() -> list[str]:
    """The same goal for each CEM-trained linear law: the gains searched on grid-5x10 run on
    grid-10x10, against those searched there (``linear_laws.py``'s transfer, 1000 starts)."""
    lines = []
    for law in LINEAR_LAWS:
        saved = linear_saved(law)
        moved = saved.get("transfer", {}).get("grid-5x10->grid-10x10")
        native = saved.get("searches", {}).get("grid-10x10", {}).get("best_eval")
        if moved is not None and native is not None:
            ratio = moved / native
            lines.append(f"- {LABELS[law]}: from grid-5x10 {moved:.4f}, searched on grid-10x10 "
                         f"{native:.4f} (1000 starts), ratio {ratio:.2f}: within 10% "
                         f"{'yes' if ratio <= 1.1 else 'no'}.")  # fmt: skip
    return ["", *lines] if lines else []


def kappa_goal_lines() -> list[str]:
    """The smallest K whose mean reward is within 5% of the best K's, per graph of the sweep:
    of the final policies, and of the best snapshots where every K measured has them."""

    def best_and_first(means: dict[str, float]) -> str:
        best = max(means.values())
        first = next(KAPPA_NAMES[m] for m in KAPPA_NAMES if m in means and means[m] >= 1.05 * best)
        top = KAPPA_NAMES[max(means, key=means.get)]
        return f"best at K = {top}; within 5% of it from K = {first}"

    lines = []
    for graph in KAPPA_GRAPHS:
        means = seed_means(graph, tuple(KAPPA_NAMES))
        if len(means) < len(KAPPA_NAMES) - 1:
            continue
        line = (f"- {graph}: {best_and_first(means)} "
                f"(K measured: {', '.join(KAPPA_NAMES[m] for m in means)})")  # fmt: skip
        snapshots = {m: [b["tracking_reward"] for _, b in chosen_snapshots(graph, m)]
                     for m in means}  # fmt: skip
        if all(snapshots.values()):
            line += "; best snapshots: " + best_and_first(
                {m: mean_ci(rewards).mean for m, rewards in snapshots.items()}
            )
        lines.append(line + ".")
    header = ["", "**Where the reward stops improving with K** (shared MAD3PG, the mean over "
              "seeds of the final policies and of their best snapshots; cost against K in the "
              "K-hop section below):", ""]  # fmt: skip
    return header + lines if lines else []


def early_stopping_section() -> list[str]:
    """Each learner's final policy beside its best snapshot on held-out starts (the runs with
    a ``best_snapshot.json``), both ÷ the consensus law."""
    lines = [
        "",
        "## Early stopping: the best snapshot on held-out starts",
        "",
        f"Every learner run saves its policy every 1000 episodes. `mad3pg evaluate RUN "
        f"--best-snapshot {TUNING_STARTS}` scores each on {TUNING_STARTS} held-out starts "
        "(seed 0, the starts the law's gains are tuned on, none of the evaluation ones) and "
        "evaluates the best on the evaluation starts. Means over the runs with a choice; the "
        "final policy over the same runs.",
        "",
        "| graph | method | seeds | final | ÷ consensus | best snapshot | ÷ consensus "
        "| chosen after episode |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    header = len(lines)
    for graph in GRAPHS:
        law = mean_reward(graph, "consensus")
        for method in (m for m in METHODS if m in LEARNERS):
            chosen = chosen_snapshots(graph, method)
            if not chosen:
                continue
            final = mean_ci(f["tracking_reward"] for f, _ in chosen).mean
            best = mean_ci(b["tracking_reward"] for _, b in chosen).mean
            episodes_chosen = ", ".join(f"{b['policy_episode']:,}" for _, b in chosen)
            lines.append(
                f"| {graph} | {LABELS[method]} | {len(chosen)} | {final:.4f} | "
                f"{final / law:.2f} | {best:.4f} | {best / law:.2f} | {episodes_chosen} |"
            )
    return [*lines, ""] if len(lines) > header else []


def transfer_rows(targets: tuple[str, ...], best: bool = False) -> list[tuple]:
    """(method, source, seed, each target's ``transfer`` or None) of every transfer source
    run with at least one result."""
    rows = [(method, source, seed, [transfer(method, source, seed, t, best) for t in targets])
            for method in TRANSFER_METHODS for source in TRANSFER_SOURCES
            for seed in METHODS[method].seeds]  # fmt: skip
    return [row for row in rows if any(row[3])]


def source_lines(rows: list[tuple], method: str) -> list[str]:
    """The table lines of ``method``'s transfer rows: one per source run."""
    return [
        f"| {LABELS[method]} | {source} | {seed} | "
        + " | ".join(f"{c['tracking_reward']:.4f}" if c else "–" for c in cells) + " |"
        for row_method, source, seed, cells in rows if row_method == method
    ]  # fmt: skip


def transfer_section() -> list[str]:
    """Zero-shot: the shared policies of the transfer sources on every graph, beside the same
    method trained on each graph itself (mean over its seeds)."""
    rows = transfer_rows(GRAPHS)
    if not rows:
        return []
    lines = [
        "",
        "## Transfer: shared policies trained on one graph, evaluated on every graph",
        "",
        "Tracking reward zero-shot (`mad3pg evaluate RUN --topology GRAPH`, 1000 evaluation "
        "starts, the first 200 at N ≥ 50); the rows '(each graph itself)': the method trained "
        "on that graph (mean over its seeds), on the same starts.",
        "",
        "| method | trained on | seed | " + " | ".join(GRAPHS) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in GRAPHS) + " |",
    ]
    for method in TRANSFER_METHODS:
        label = LABELS[method]
        lines += source_lines(rows, method)
        native = [_reward(mean_reward(g, method, first=transfer_starts(g))) for g in GRAPHS]
        lines.append(f"| {label} | (each graph itself) | – | " + " | ".join(native) + " |")
    return [*lines, ""]


def best_transfer_section() -> list[str]:
    """Zero-shot at N = 100, early-stopped: each transfer source's best snapshot on
    ``BEST_TRANSFER_TARGETS``, beside the best snapshots of the runs trained there, on the same
    starts (the first 200 evaluation starts)."""
    rows = transfer_rows(BEST_TRANSFER_TARGETS, best=True)
    if not rows:
        return []
    lines = [
        "## Transfer of the best snapshots to N = 100",
        "",
        "Each source run's best snapshot (early stopping, above) evaluated zero-shot on the "
        "first 200 evaluation starts, beside the best snapshots of the method's runs trained "
        "on that graph and the two laws, on the same starts (mean over those runs).",
        "",
        "| method | trained on | seed | " + " | ".join(BEST_TRANSFER_TARGETS) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in BEST_TRANSFER_TARGETS) + " |",
    ]
    for method in TRANSFER_METHODS:
        label = LABELS[method]
        lines += source_lines(rows, method)
        native = []
        for target in BEST_TRANSFER_TARGETS:
            chosen = [b["episode_rewards"][:200] for _, b in chosen_snapshots(target, method)]
            native.append(_reward(mean_ci(sum(r) / len(r) for r in chosen).mean))
        lines.append(f"| {label} | (each graph itself) | – | " + " | ".join(native) + " |")
    for method in ("consensus", "consensus-tuned"):
        laws = [_reward(mean_reward(target, method, first=200)) for target in BEST_TRANSFER_TARGETS]
        lines.append(f"| {LABELS[method]} | (each graph itself) | – | " + " | ".join(laws) + " |")
    return [*lines, ""]


def kappa_section() -> list[str]:
    """The K sweep: shared MAD3PG's tracking reward against its critic's hops."""
    names = KAPPA_NAMES
    if not any(results_of(g, m) for g in KAPPA_GRAPHS for m in HOPS):
        return []
    lines = [
        "## K-hop critics: shared MAD3PG with `--critic-hops K`",
        "",
        "Tracking reward, mean ± 95% t-interval over seeds (K = 1 is MAD3PG's view, `all` "
        "MADDPG's); the rows 'best snapshot': the mean of each run's best snapshot (early "
        "stopping, above).",
        "",
        "| graph | " + " | ".join(f"K = {k}" for k in names.values()) + " |",
        "| --- | " + " | ".join("---" for _ in names) + " |",
    ]
    costs = json.loads(HOPS_BENCHMARK.read_text()) if HOPS_BENCHMARK.exists() else []
    for graph in KAPPA_GRAPHS:
        cells = [mean_ci(e["tracking_reward"] for e in results_of(graph, m)) for m in names]
        lines.append(f"| {graph} | " + " | ".join(c.format() for c in cells) + " |")
        best = [_reward(mean_ci(b["tracking_reward"] for _, b in chosen_snapshots(graph, m)).mean)
                for m in names]  # fmt: skip
        lines.append(f"| {graph}, best snapshot | " + " | ".join(best) + " |")
        for cost in (c for c in costs if c["graph"] == graph):
            ms = {row["hops"]: f"{row['update_ms']:.1f} (\\|V\\| = {row['critic_slots']})"
                  for row in cost["rows"]}  # fmt: skip
            lines.append(
                f"| {graph}, ms/update | " + " | ".join(ms[k] for k in names.values()) + " |"
            )
    if costs:
        lines += ["", "ms/update: `benchmarks/results/critic_hops.md` (2 threads, idle machine)."]
    return [*lines, ""]


def periodic_evaluations(run: Run) -> list[tuple[int, float]]:
    """(episode, tracking reward) of a finished learner run's periodic evaluations, from its
    record's evaluations.csv; empty for a yardstick or a run without a record."""
    path = RECORDS / run.name / "evaluations.csv"
    if run.method not in LEARNERS or not finished(run.name) or not path.exists():
        return []
    header, rows = read_table(path)
    episode, reward = header.index("episode"), header.index("tracking_reward")
    return [(int(row[episode]), float(row[reward])) for row in rows]


def levelling_off(rewards: list[tuple[int, float]], within: float = 0.05) -> tuple[int, int]:
    """(episode of the best periodic evaluation, first episode within ``within`` of it) from
    (episode, tracking reward) pairs; rewards are negative, so within 5% is ≥ 1.05 × best."""
    best_episode, best = max(rewards, key=lambda pair: pair[1])
    first = next(episode for episode, reward in rewards if reward >= best * (1 + within))
    return best_episode, first


def budget_section() -> list[str]:
    """Each learner run's periodic evaluations: where its curve levels off, against its
    budget (the evidence for ``episodes``)."""
    lines = [
        "## Budgets: where the curves level off",
        "",
        "Periodic evaluations (every 1000 episodes, 100 starts): the best one, and the first "
        "within 5% of it. A first episode well inside the budget says the budget was enough "
        "for that curve; one near its end, that more episodes might still help.",
        "",
        "| run | budget | best periodic (episode) | first within 5% of it | final |",
        "| --- | --- | --- | --- | --- |",
    ]
    for run in sorted(study(), key=lambda r: (AGENTS[r.graph], r.graph, r.method, r.seed)):
        rows = periodic_evaluations(run)
        if not rows:
            continue
        best_episode, first = levelling_off(rows)
        best = max(reward for _, reward in rows)
        lines.append(
            f"| {run.name} | {episodes(run):,} | {best:.4f} ({best_episode:,}) | "
            f"{first:,} | {finished(run.name)['tracking_reward']:.4f} |"
        )
    return [*lines, ""] if len(lines) > 6 else []


def mean_reward(graph: str, method: str, first: int | None = None) -> float:
    """The mean over seeds of the tracking reward, or of its ``first`` evaluation starts."""
    if first is None:
        return mean_ci(e["tracking_reward"] for e in results_of(graph, method)).mean
    rewards = [e["episode_rewards"][:first] for e in results_of(graph, method)]
    return mean_ci(sum(r) / len(r) for r in rewards).mean


def _reward(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:.4f}"


def figure(path: Path) -> None:
    """Tracking reward against N: each method's mean over seeds per graph (graphs of one N
    side by side), the yardsticks as lines; symlog y, as the rewards span orders."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    positions = {g: k for k, g in enumerate(GRAPHS)}
    for method in ROWS:
        points = [(positions[g], mean_reward(g, method)) for g in GRAPHS]
        points = [(x, y) for x, y in points if not math.isnan(y)]
        if points and method != "random":
            style = "--" if method in ("consensus", "consensus-tuned", "mpc") else "o-"
            ax.plot(*zip(*points), style, label=LABELS[method])
    ax.set_xticks(range(len(GRAPHS)), [f"{g}\nN={AGENTS[g]}" for g in GRAPHS], fontsize=7)
    ax.set_yscale("symlog", linthresh=0.01)
    ax.set_ylabel("tracking reward (symlog)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


PERIODIC_STARTS = 100  # a run's periodic evaluations: the first 100 of its 1000 final starts


def curves_figure(path: Path) -> None:
    """One panel per graph with a learner record: each run's periodic evaluations against
    episodes, the yardsticks on the same starts as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    graphs = [g for g in GRAPHS if any(results_of(g, m) for m in LEARNERS)]
    if not graphs:
        return
    columns = min(3, len(graphs))
    rows = math.ceil(len(graphs) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.0 * rows), squeeze=False)
    colours = {method: plt.get_cmap("tab20")(k % 20) for k, method in enumerate(LEARNERS)}
    for ax, graph in zip(axes.flat, graphs):
        for run in (r for r in study() if r.graph == graph):
            points = periodic_evaluations(run)
            if not points:
                continue
            label = run.method if run.seed == 0 else None
            ax.plot(*zip(*points), color=colours[run.method], lw=1, label=label)
        for method, style in (("consensus", "k--"), ("consensus-tuned", "k:"), ("mpc", "g--")):
            level = mean_reward(graph, method, first=PERIODIC_STARTS)
            if not math.isnan(level):
                ax.axhline(level, color=style[0], ls=style[1:], lw=1, label=LABELS[method])
        ax.set_title(f"{graph} (N = {AGENTS[graph]})", fontsize=9)
        ax.set_xlabel("episode", fontsize=8)
        ax.set_ylabel("tracking reward", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(graphs) :]:
        ax.axis("off")
    labelled = {}  # one legend for every panel's lines
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            labelled.setdefault(label, handle)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.legend(labelled.values(), labelled.keys(), loc="lower center", ncol=4, fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--runs", type=Path, default=ROOT / "runs" / "learning_at_scale")
    parser.add_argument(
        "--only", nargs="+", help="run names (GRAPH__METHOD__sSEED) to run, in this order"
    )
    parser.add_argument("--report-only", action="store_true", help="tabulate, run nothing")
    parser.add_argument(
        "--no-report", action="store_true",
        help="run and record, but draw neither the report nor its figures (a study split "
        "between worktrees, whose records are gathered and tabulated in one place)",
    )  # fmt: skip
    parser.add_argument(
        "--best-snapshots", action="store_true",
        help="first choose the best snapshot of every finished learner run whose folder is in "
        "RUNS and whose record has no choice yet, and keep the chosen policy",
    )  # fmt: skip
    parser.add_argument(
        "--park", nargs="+", metavar="NAME",
        help="pack these unfinished runs' state from RUNS into results/learning_at_scale/parked/"
        " (commit it: the next machine resumes them there) and run nothing",
    )  # fmt: skip
    args = parser.parse_args()
    if args.report_only and args.no_report:
        parser.error("--report-only and --no-report: nothing to do")
    if args.park:
        park_runs(parser, args.park, args.runs)
        return
    if args.best_snapshots:
        for run in (r for r in study() if r.method in LEARNERS):
            best_snapshot(run, args.runs)
    todo = [] if args.report_only else [r for r in study() if not finished(r.name)]
    if args.only:
        unknown = sorted(set(args.only) - {run.name for run in study()})
        if unknown:
            parser.error(f"--only: not runs of the study: {', '.join(unknown)}")
        todo = sorted(
            (r for r in todo if r.name in args.only), key=lambda r: args.only.index(r.name)
        )
    else:
        todo.sort(key=priority)
    # runs already begun first (the sort is stable: the order above within each part)
    todo.sort(key=lambda run: not (args.runs / run.name / "checkpoint.pt").exists()
              and not parked(run.name).exists())  # fmt: skip
    args.runs.mkdir(parents=True, exist_ok=True)

    def redraw() -> None:  # as each run finishes
        REPORT.write_text(report())

    after_each = (lambda: None) if args.no_report else redraw
    failed = run_all(todo, lambda run: execute(run, args.runs), args.jobs, after_each)
    if not args.no_report:
        REPORT.write_text(report())
        figure(REPORT.with_suffix(".png"))
        curves_figure(REPORT.with_name("learning_at_scale_curves.png"))
        print(REPORT.read_text())
    if failed:
        raise SystemExit(f"{len(failed)} run(s) failed; rerun to retry them")


def park_runs(parser: argparse.ArgumentParser, names: list[str], runs: Path) -> None:
    """``--park``: every name checked before the first archive is written."""
    known = {run.name for run in study()}
    if unknown := sorted(set(names) - known):
        parser.error(f"--park: not runs of the study: {', '.join(unknown)}")
    if done := [name for name in names if finished(name)]:
        parser.error(f"--park: finished (their record is in the repository): {', '.join(done)}")
    if missing := [name for name in names if not (runs / name / "checkpoint.pt").exists()]:
        parser.error(f"--park: no checkpoint in {runs} for: {', '.join(missing)}")
    for name in names:
        archive = parked(name)
        episode = park(runs / name, archive)
        size = archive.stat().st_size / 1e6
        print(f"{name}: parked at episode {episode} in {archive.relative_to(ROOT)} ({size:.1f} MB)")


if __name__ == "__main__":
    main()
