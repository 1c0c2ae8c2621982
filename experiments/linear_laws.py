"""How far a better *linear* local law gets past the consensus law: a cross-entropy search.

    python experiments/linear_laws.py [--graphs paper-n3 ...] [--iterations 15] [--out FILE.md]

The consensus law (``consensus.py``) is u_i = K_p Σ α_ij Δp_ij + K_d Σ α_ij Δv_ij (the target
slot among the sums). This searches the wider family of laws linear in what o_i holds,

    u_i = clip(g_1 S_p + g_2 S_v + g_3 T_p + g_4 T_v + g_5 v_i + (g_6 S_p + g_7 S_v) / d_i, −1, 1),

S_p, S_v the α-weighted sums of the neighbour slots' relative positions and velocities, T_p,
T_v the target slot's (β-weighted), v_i the agent's own velocity and d_i its number of
neighbour slots: the target apart from the neighbours, damping or feed-forward on v_i, and a
degree-normalised term, so one gain vector serves every degree. The law is g = (4, 1, 4, 1, 0,
0, 0). Every candidate is a distributed policy with the same information as a learned actor.

The search (``consensus.search_linear_gains``, what ``mad3pg tune-law --family linear`` runs):
the cross-entropy method from the law, ``population`` candidates per iteration on the same
``starts`` training starts (``--seed``, 0, which also seeds the draws), the best ``elites``
refit a diagonal Gaussian;
the best candidate seen and the last mean are then evaluated on the runs' 1000 evaluation
starts (seed 1,000,000). The question it answers: is the gap between the law and the MPC
there for a local law to take, or does it need information a local policy lacks? The best
gains of ``TRANSFER_SOURCES`` are then run on every graph: one gain vector serves any N and
degree, so a law found on 10 or 50 agents runs on 100.

``--contacts`` adds an eighth gain, c × the action that cancels the contact force of the
neighbours o_i shows (``consensus.contact_cancelling``, what ``--contact-compensation`` adds to
the law), started at c = 1: on the undirected graphs the contacts are most of the margin to
the MPC, and the law tuned with c takes 65-83% of it (``learning_at_scale.md``). Its default
output is ``results/linear_laws_contacts.md``.

Each finished search goes to ``FILE.json`` at once; a rerun with the same settings goes on
from it (``learning_at_scale.py`` reads it for its table).
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

import torch

from mad3pg.algorithms.consensus import (
    LINEAR_GAINS,
    LINEAR_SEARCH,
    LINEAR_START,
    linear_local_action,
    search_linear_gains,
)
from mad3pg.algorithms.set_encoders import SlotLayout
from mad3pg.env.physics import ContactModel
from mad3pg.env.tracking import TrackingConfig
from mad3pg.evaluation import evaluate_policy
from mad3pg.reproduce.statistics import paired_margin_share
from mad3pg.topology import Topology, resolve_topology

ROOT = Path(__file__).parents[1]
GRAPHS = ("paper-n3", "paper-n5-a1", "tree-10", "chain-20", "grid-4x5", "grid-5x10",
          "geometric-50", "grid-10x10", "geometric-100")  # learning_at_scale's graphs  # fmt: skip
TRANSFER_SOURCES = ("tree-10", "grid-5x10")  # as in learning_at_scale
GAINS = LINEAR_GAINS
CONTACT_GAIN = "c"  # --contacts' eighth gain
EVAL_SEED, EVAL_STARTS = 1_000_000, 1000
STUDY_RECORDS = ROOT / "results" / "learning_at_scale" / "runs"  # the law's and MPC's records


def linear_law(gains: torch.Tensor, layout: SlotLayout) -> Callable[[torch.Tensor], torch.Tensor]:
    """The law above for ``gains`` [7] on ``layout``'s slots (``consensus.linear_local_action``):
    obs [E, N, D] -> actions; with an eighth gain c, plus c × ``contact_cancelling`` before
    the clip."""
    contact = ContactModel.of(TrackingConfig()) if len(gains) > len(GAINS) else None
    g = gains.tolist()
    return lambda obs: linear_local_action(obs, g, layout, contact)


@functools.cache
def graph_and_slots(graph: str) -> tuple[Topology, SlotLayout]:
    """Built once per graph: a search scores hundreds of candidates on it."""
    topology = resolve_topology(graph)
    return topology, SlotLayout.build(topology)


def reward(gains: torch.Tensor, graph: str, starts: int, seed: int) -> float:
    """Tracking reward of the linear law ``gains`` on ``graph`` over ``starts`` starts."""
    topology, layout = graph_and_slots(graph)
    policy = linear_law(gains, layout)
    return evaluate_policy(policy, topology, TrackingConfig(), starts, seed)["tracking_reward"]


def search(graph: str, args: argparse.Namespace) -> dict:
    """The search on ``graph``'s training starts, then its law, best and last mean on the
    evaluation starts."""
    started = time.perf_counter()
    topology, _ = graph_and_slots(graph)
    search = (args.contacts, args.iterations, args.population, args.elites)
    found = search_linear_gains(topology, TrackingConfig(), args.starts, args.seed, *search)
    law = torch.tensor(LINEAR_START)
    best, mean = torch.tensor(found["linear_gains"]), torch.tensor(found["mean_gains"])
    best_train, history = found["tracking_reward"], found["history"]
    evaluated = {name: reward(gains, graph, EVAL_STARTS, EVAL_SEED)
                 for name, gains in (("law", law), ("best", best), ("mean", mean))}  # fmt: skip
    return {"graph": graph, "law_train": reward(law, graph, args.starts, args.seed),
            "best_train": best_train, "best_gains": best.tolist(), "mean_gains": mean.tolist(),
            "history": history, **{f"{name}_eval": value for name, value in evaluated.items()},
            "wall_seconds": time.perf_counter() - started}  # fmt: skip


def margin_on_mpc_starts(gains: torch.Tensor, graph: str) -> dict | None:
    """The best law's share of the law-to-MPC margin on the starts of the graph's MPC record
    in ``learning_at_scale``'s records, paired start by start with the law's record, with its
    95% bootstrap interval over those starts; None without both records."""
    paths = [STUDY_RECORDS / f"{graph}__{law}__s0" / "eval.json" for law in ("consensus", "mpc")]
    if not all(path.exists() for path in paths):
        return None
    law, mpc = (json.loads(path.read_text())["episode_rewards"] for path in paths)
    topology, layout = graph_and_slots(graph)
    found = evaluate_policy(linear_law(gains, layout), topology, TrackingConfig(), len(mpc),
                            EVAL_SEED)["episode_rewards"]  # fmt: skip
    share, low, high = paired_margin_share(found, law[: len(mpc)], mpc)
    return {"starts": len(mpc), "share": share, "low": low, "high": high}


def gain_names(settings: dict) -> tuple[str, ...]:
    return (*GAINS, CONTACT_GAIN) if settings.get("contacts") else GAINS


def report(saved: dict) -> str:
    settings = saved["settings"]
    lines = [
        "# Linear local laws against the consensus law (cross-entropy search)",
        "",
        f"`python experiments/linear_laws.py --iterations {settings['iterations']} "
        f"--population {settings['population']} --elites {settings['elites']} --starts "
        f"{settings['starts']} --seed {settings['seed']}"
        f"{' --contacts' if settings.get('contacts') else ''}` on "
        f"{platform.processor() or platform.machine()}, torch {torch.__version__}, 1 thread. "
        "The family and the search: the script's docstring. Tracking reward on the 1000 "
        "evaluation starts (the search saw only training starts); ÷ law below 1 is better.",
        "",
        "Share of the margin: (R − R_law) / (R_MPC − R_law) of the best law on the starts of "
        "the graph's MPC record (`learning_at_scale.py`; 1000, 200 from N = 50), start by "
        "start against the law's record, with its 95% bootstrap interval over those starts.",
        "",
        "| graph | consensus law | best linear law | ÷ law | last mean | ÷ law | share of the "
        "margin to the MPC | best gains "
        f"({', '.join(gain_names(settings))}) | search s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in saved["searches"].values():
        gains = ", ".join(f"{g:.2f}" for g in r["best_gains"])
        margin = saved.get("margin", {}).get(r["graph"])
        share = "–" if margin is None else (
            f"{margin['share']:.3f} ({margin['low']:.3f}-{margin['high']:.3f}; "
            f"{margin['starts']} starts)"
        )  # fmt: skip
        lines.append(
            f"| {r['graph']} | {r['law_eval']:.5f} | {r['best_eval']:.5f} | "
            f"{r['best_eval'] / r['law_eval']:.3f} | {r['mean_eval']:.5f} | "
            f"{r['mean_eval'] / r['law_eval']:.3f} | {share} | {gains} | "
            f"{r['wall_seconds']:,.0f} |"
        )
    targets = list(saved["searches"])
    sources = [
        s for s in TRANSFER_SOURCES if any(k.startswith(f"{s}->") for k in saved["transfer"])
    ]
    if sources:
        lines += [
            "",
            "## Transfer: the best gains of one graph on every graph",
            "",
            "Tracking reward on each graph's evaluation starts, ÷ that graph's consensus law in "
            "brackets; the last row: each graph's own search.",
            "",
            "| found on | " + " | ".join(targets) + " |",
            "| --- | " + " | ".join("---" for _ in targets) + " |",
        ]
        for source in sources:
            cells = []
            for target in targets:
                value = saved["transfer"].get(f"{source}->{target}")
                law = saved["searches"][target]["law_eval"]
                cells.append("–" if value is None else f"{value:.4f} ({value / law:.2f})")
            lines.append(f"| {source} | " + " | ".join(cells) + " |")
        own = [f"{r['best_eval']:.4f} ({r['best_eval'] / r['law_eval']:.2f})"
               for r in saved["searches"].values()]  # fmt: skip
        lines.append("| (each graph itself) | " + " | ".join(own) + " |")
    return "\n".join([*lines, ""])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--graphs", nargs="+", default=list(GRAPHS))
    for name, value in LINEAR_SEARCH.items():
        parser.add_argument(f"--{name}", type=int, default=value)
    parser.add_argument("--starts", type=int, default=100, help="training starts per score")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--contacts",
        action="store_true",
        help="add the gain c on the observed contact force's cancelling action",
    )
    parser.add_argument("--out", type=Path, default=None,
                        help="default: results/linear_laws.md (with --contacts, "
                        "results/linear_laws_contacts.md)")  # fmt: skip
    args = parser.parse_args()
    name = "linear_laws_contacts.md" if args.contacts else "linear_laws.md"
    args.out = args.out or ROOT / "results" / name
    if not 2 <= args.elites <= args.population:
        parser.error(f"--elites must be in 2..--population, got {args.elites}")
    try:  # every graph before the first search, so a typo fails at once
        for graph in args.graphs:
            resolve_topology(graph)
    except ValueError as error:
        parser.error(str(error))
    settings = {
        k: getattr(args, k) for k in ("iterations", "population", "elites", "starts", "seed")
    }
    settings |= {"contacts": True} if args.contacts else {}  # the first searches' files lack it
    path = args.out.with_suffix(".json")  # the searches so far: a rerun goes on from them
    saved = json.loads(path.read_text()) if path.exists() else {"settings": settings}
    if saved["settings"] != settings:
        parser.error(f"{path} holds searches with other settings ({saved['settings']}); "
                     "give another --out or the same settings")  # fmt: skip
    saved.setdefault("searches", {})
    saved.setdefault("transfer", {})
    torch.set_num_threads(1)
    for graph in args.graphs:
        if graph not in saved["searches"]:
            saved["searches"][graph] = result = search(graph, args)
            path.write_text(json.dumps(saved, indent=1) + "\n")
            print(f"{graph}: law {result['law_eval']:.5f}, best {result['best_eval']:.5f} "
                  f"({result['wall_seconds']:.0f} s)", flush=True)  # fmt: skip
    saved.setdefault("margin", {})
    for graph, found in saved["searches"].items():
        if graph not in saved["margin"]:
            margin = margin_on_mpc_starts(torch.tensor(found["best_gains"]), graph)
            if margin is not None:
                saved["margin"][graph] = margin
                path.write_text(json.dumps(saved, indent=1) + "\n")
    for source in (s for s in TRANSFER_SOURCES if s in saved["searches"]):
        gains = torch.tensor(saved["searches"][source]["best_gains"])
        for target in args.graphs:
            if f"{source}->{target}" not in saved["transfer"]:
                value = reward(gains, target, EVAL_STARTS, EVAL_SEED)
                saved["transfer"][f"{source}->{target}"] = value
                path.write_text(json.dumps(saved, indent=1) + "\n")
    args.out.write_text(report(saved))
    print(args.out.read_text())


if __name__ == "__main__":
    main()
