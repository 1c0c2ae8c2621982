"""``DIR/report.md`` with Tables 3 and 4 next to the paper's numbers, the same tables as CSV
and JSON, the per-run results in the ``marl-eval`` layout, and Figures 3-7, all from the run
folders in ``DIR/runs`` (and ``DIR/reproduction.json``, the budget and machine, if present).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from mad3pg.files import (
    FolderLock,
    atomic_write_bytes,
    atomic_write_text,
    csv_text,
    refuse_symlink,
)
from mad3pg.paths import repository_relative, with_option_value
from mad3pg.reproduce.aggregate import (
    Run,
    Summary,
    against_yardsticks,
    balanced_marl_eval,
    marl_eval_json,
    marl_eval_problems,
    method_scores,
    read_runs,
    table3,
    table4,
)
from mad3pg.reproduce.figures import (
    FIGURES,
    fig3_reward_vs_time,
    fig4_training_time,
    fig5_learning_curves,
    fig6_trajectories,
    fig7_trajectories,
    performance_profiles,
)
from mad3pg.reproduce.grid import (
    LABELS,
    METHODS,
    PAPER_TABLE3,
    PAPER_TABLE4,
    REWARDS,
    TABLE3_GRAPH,
    TABLE4_GRAPHS,
    YARDSTICKS,
    learns,
    method_name,
)
from mad3pg.reproduce.statistics import iqm_interval, probability_of_improvement, ratio_text

MAD3PG_ROWS = ("mad3pg", method_name("mad3pg", "tuned"))  # Fig. 7's, and P(row > method)

ROWS = (*METHODS, *YARDSTICKS)  # the faithful rows; a learner preset's follow when it has runs


def _number(value: float) -> float | None:
    return None if math.isnan(value) else value


def _summary_json(summary: Summary) -> dict:
    return {"mean": _number(summary.mean), "ci95": _number(summary.half_width), "n": summary.n}


def table_rows(runs: list[Run]) -> list[str]:
    """The five methods and the yardsticks, then each learner preset's rows that have runs."""
    return [*ROWS, *(m for m in LABELS if m not in ROWS and any(r.method == m for r in runs))]


def build_tables(runs: list[Run]) -> tuple[dict, list[str], dict, list[str]]:
    """Table 3 over the reward schemes present on paper-n3, Table 4 over the N = 5 graphs
    present; rows: ``table_rows``; every cell with its ratio to the consensus law and its share
    of the consensus-to-MPC margin (``against_yardsticks``)."""
    rewards = [r for r in REWARDS if any(x.graph == TABLE3_GRAPH and x.reward == r for x in runs)]
    graphs = [g for g in TABLE4_GRAPHS if any(x.graph == g for x in runs)]
    rows = table_rows(runs)
    t3 = against_yardsticks(table3(runs, rows, rewards, TABLE3_GRAPH), "reward")
    return t3, rewards, against_yardsticks(table4(runs, rows, graphs), "mean"), graphs


def _table3_markdown(table: dict, rewards: list[str]) -> list[str]:
    header = ["method"]
    for reward in rewards:
        header += [f"{REWARDS[reward]} reward", "paper", "time (s)", "paper time (s)"]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for method in table:
        cells = [LABELS[method]]
        for reward in rewards:
            cell = table[method][reward]
            paper = PAPER_TABLE3.get(method, {}).get(reward)
            cells += [
                cell["reward"].format(4),
                f"{paper[0]:.3f}" if paper else "",
                cell["seconds"].format(0) if learns(method) else "–",
                f"{paper[1]}" if paper else "",
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _table4_markdown(table: dict, graphs: list[str]) -> list[str]:
    header = ["method"]
    for graph in graphs:
        header += [f"{graph[-2:].upper()} E(r)", f"{graph[-2:].upper()} D(r)"]
    header += ["paper E(r)", "paper D(r)"]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for method in table:
        cells = [LABELS[method]]
        for graph in graphs:
            cell = table[method][graph]
            cells += [cell["mean"].format(3, scientific=True), cell["var"].format(3, True)]
        paper = PAPER_TABLE4.get(method)
        cells += [f"{paper[0]:.3g}", f"{paper[1]:.3g}"] if paper else ["", ""]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _yardstick_markdown(table: dict, tasks: list[str], names: dict[str, str]) -> list[str]:
    """Each method's cells against the yardsticks: R / R_consensus (below 1: better than the
    law) and its share of the consensus-to-MPC margin (1: the MPC's reward)."""
    header = ["method"]
    for task in tasks:
        header += [f"{names[task]} ÷ consensus", f"{names[task]} share of margin"]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for method in table:
        cells = [LABELS[method]]
        for task in tasks:
            cell = table[method][task]
            cells += [ratio_text(cell["ratio_to_consensus"]), ratio_text(cell["margin_share"])]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _write_csv(path: Path, header: list[str], rows: list[list]) -> None:
    atomic_write_text(path, csv_text([header, *rows]))


TABLE3_COLUMNS = [
    "method",
    "reward",
    "seeds",
    "tracking_reward_mean",
    "tracking_reward_ci95",
    "seconds_mean",
    "seconds_ci95",
    "paper_tracking_reward",
    "paper_seconds",
    "ratio_to_consensus",
    "margin_share",
]
TABLE4_COLUMNS = ["method", "graph", "seeds", "E_r_mean", "E_r_ci95", "D_r_mean", "D_r_ci95",
                  "seconds_mean", "paper_E_r", "paper_D_r", "ratio_to_consensus",
                  "margin_share"]  # fmt: skip


def _table3_row(method: str, reward: str, cell: dict) -> list:
    paper = PAPER_TABLE3.get(method, {}).get(reward, (None, None))
    score, seconds = cell["reward"], cell["seconds"]
    return [method, reward, score.n, _number(score.mean), _number(score.half_width),
            _number(seconds.mean), _number(seconds.half_width), *paper,
            *_yardstick_values(cell)]  # fmt: skip


def _table4_row(method: str, graph: str, cell: dict) -> list:
    paper = PAPER_TABLE4.get(method, (None, None))
    mean, var = cell["mean"], cell["var"]
    return [method, graph, mean.n, _number(mean.mean), _number(mean.half_width),
            _number(var.mean), _number(var.half_width), _number(cell["seconds"].mean),
            *paper, *_yardstick_values(cell)]  # fmt: skip


def _yardstick_values(cell: dict) -> list[float | None]:
    return [_number(cell["ratio_to_consensus"]), _number(cell["margin_share"])]


def _json_value(value):
    if isinstance(value, Summary):
        return _summary_json(value)
    return _number(value) if isinstance(value, float) else value  # NaN is not JSON: null


def write_tables(out: Path, t3: dict, rewards: list[str], t4: dict, graphs: list[str]) -> None:
    """``table3.csv``, ``table4.csv`` and ``tables.json`` (both, with the paper's numbers)."""
    rows3 = [_table3_row(m, r, t3[m][r]) for m in t3 for r in rewards]
    rows4 = [_table4_row(m, g, t4[m][g]) for m in t3 for g in graphs]
    _write_csv(out / "table3.csv", TABLE3_COLUMNS, rows3)
    _write_csv(out / "table4.csv", TABLE4_COLUMNS, rows4)

    def cell_json(cell: dict) -> dict:
        return {k: _json_value(v) for k, v in cell.items()}

    tables = {
        "table3": {m: {r: cell_json(t3[m][r]) for r in rewards} for m in t3},
        "table4": {m: {g: cell_json(t4[m][g]) for g in graphs} for m in t4},
        "paper": {"table3": PAPER_TABLE3, "table4": PAPER_TABLE4},
    }
    atomic_write_text(out / "tables.json", json.dumps(tables, indent=2) + "\n")


def write_figures(out: Path, runs: list[Run], t3: dict, rewards, graphs) -> list[Path]:
    """Every figure the runs allow; returns the files written."""
    figures = out / "figures"
    refuse_symlink(figures)
    figures.mkdir(exist_ok=True)
    written = []
    if rewards:
        written.append(fig3_reward_vs_time(t3, rewards, figures / FIGURES["fig3"]))
        written.append(fig4_training_time(t3, rewards, figures / FIGURES["fig4"]))
    panels = [(TABLE3_GRAPH, r) for r in rewards] + [(g, "private") for g in graphs]
    if panels:
        written.append(fig5_learning_curves(runs, panels, figures / FIGURES["fig5"]))
    mad3pg_n3 = sorted(
        (r for r in runs if r.method == "mad3pg" and r.graph == TABLE3_GRAPH),
        key=lambda r: (r.reward != "private", r.seed),
    )
    if mad3pg_n3 and fig6_trajectories(mad3pg_n3[0], figures / FIGURES["fig6"]):
        written.append(figures / FIGURES["fig6"])
    n5 = [  # the faithful MAD3PG and, beside it, the tuned one
        min(c, key=lambda r: r.seed)
        for g in graphs
        for method in MAD3PG_ROWS
        if (c := [r for r in runs if r.method == method and r.graph == g])
    ]
    if n5 and fig7_trajectories(n5, figures / FIGURES["fig7"]):
        written.append(figures / FIGURES["fig7"])
    return written


TUNED_PANEL = "Tuned DDPG family beside the faithful methods (the tasks with tuned runs)"


def statistics_panels(runs: list[Run], rewards, graphs) -> dict[str, dict]:
    """Table title -> method -> task -> scores, for the robust statistics and profiles: the
    faithful methods per table, and the tuned DDPG family beside every faithful method on the
    tasks the tuned runs cover."""
    tuned = [r for r in runs if r.method.endswith("-tuned")]
    runs = [r for r in runs if r.method in ROWS]
    panels = {}
    if rewards:
        cells = {f"{TABLE3_GRAPH} {r}": {"graph": TABLE3_GRAPH, "reward": r} for r in rewards}
        panels["Table 3 (N = 3)"] = method_scores(runs, cells)
    if graphs:
        cells = {g: {"graph": g, "reward": "private"} for g in graphs}
        panels["Table 4 (N = 5, A1-A4)"] = method_scores(runs, cells)
    if tuned:
        tasks = sorted({(r.graph, r.reward) for r in tuned})
        cells = {f"{g} {r}": {"graph": g, "reward": r} for g, r in tasks}
        panels[TUNED_PANEL] = method_scores(runs + tuned, cells)
    return {title: scores for title, scores in panels.items() if scores}


def _statistics_markdown(panels: dict[str, dict]) -> list[str]:
    lines = [
        "## Robust statistics (Agarwal et al., 2021)",
        "",
        "Beside the t-intervals: the interquartile mean (IQM) of all a method's runs in a "
        "table (its tasks pooled), its 95% interval from 2000 stratified bootstrap resamples "
        "(runs resampled within each task, seed 0), and the probability that a MAD3PG run "
        "(faithful, and tuned where tuned runs are) scores above a run of the method (per "
        "task, ties a half; averaged over the tasks both have). The "
        "yardsticks are deterministic: one run per task. Performance profiles: "
        f"`figures/{FIGURES['profiles']}`.",
        "",
    ]
    for title, scores in panels.items():
        references = [m for m in MAD3PG_ROWS if m in scores]
        lines += [
            f"### {title}",
            "",
            "| method | runs | IQM | 95% interval |"
            + "".join(f" P({LABELS[ref]} > method) |" for ref in references),
            "| --- | --- | --- | --- |" + " --- |" * len(references),
        ]
        for method in [m for m in LABELS if m in scores]:
            iqm, low, high = iqm_interval(scores[method])
            runs = sum(len(v) for v in scores[method].values())
            improvements = [
                f"{probability_of_improvement(scores[ref], scores[method]):.2f}"
                if ref != method and set(scores[ref]) & set(scores[method])
                else "–"  # itself, or no task in common (a partial grid)
                for ref in references
            ]
            cells = [LABELS[method], str(runs), f"{iqm:.4f}", f"[{low:.4f}, {high:.4f}]"]
            lines.append("| " + " | ".join(cells + improvements) + " |")
        lines.append("")
    return lines


def write_policies(out: Path, runs: list[Run]) -> None:
    """``out/policies/RUN.pt``: each compact record's final policy (its run config inside), to
    use without the run folder: ``mad3pg evaluate``/``render FILE.pt`` or
    ``mad3pg.training.pretrained_policy``."""
    records = [run for run in runs if (run.path / "actor.pt").exists()]
    if not records:
        return
    folder = out / "policies"
    refuse_symlink(folder)
    folder.mkdir(exist_ok=True)
    for run in records:
        data = (run.path / "actor.pt").read_bytes()
        target = folder / f"{run.path.name}.pt"
        if not target.exists() or target.read_bytes() != data:
            atomic_write_bytes(target, data)


def write_report(out: str | Path) -> Path:
    """Aggregate ``out/runs`` into ``out/report.md`` and its tables and figures, holding the
    folder's lock (one writer at a time)."""
    out = Path(out)
    if not out.is_dir():
        raise ValueError(f"{out} is not a reproduction folder (it holds runs/)")
    with FolderLock(out):
        return _write_report(out)


def _write_report(out: Path) -> Path:
    runs = read_runs(out)
    if not runs:
        raise ValueError(f"{out} holds no finished runs (no {out}/runs/*/eval.json)")
    t3, rewards, t4, graphs = build_tables(runs)
    write_tables(out, t3, rewards, t4, graphs)
    write_policies(out, runs)
    marl_eval, left_out = balanced_marl_eval(marl_eval_json(runs))
    atomic_write_text(out / "marl_eval.json", json.dumps(marl_eval) + "\n")
    figures = write_figures(out, runs, t3, rewards, graphs)
    if panels := statistics_panels(runs, rewards, graphs):
        figures.append(performance_profiles(panels, out / "figures" / FIGURES["profiles"]))
    meta_path = out / "reproduction.json"
    invocations = json.loads(meta_path.read_text())["invocations"] if meta_path.exists() else []
    lines = [*_preamble(runs, invocations, out), *_tables_markdown(t3, rewards, t4, graphs)]
    if panels:
        lines += _statistics_markdown(panels)
    lines += _figures_markdown(figures) + _marl_eval_notes(marl_eval, left_out) + FILES_NOTE
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines))
    return report


def _preamble(runs: list[Run], invocations: list[dict], out: Path) -> list[str]:
    episodes = sorted({r.episodes for r in runs if learns(r.method)})
    lines = [
        "# MAD3PG reproduction: Tables 3 and 4, Figures 3-7",
        "",
        f"- runs: {len(runs)} finished run folders in `runs/`, "
        f"{', '.join(map(str, episodes))} training episodes per learning run (the paper: "
        "25,000)",
    ]
    lines += [_invocation_line(meta, out) for meta in invocations]
    return lines + [
        "- every cell: mean over seeds ± half-width of the 95% Student-t confidence interval "
        "(n=1: a single seed, no interval); evaluation on the same 1000 fixed starts for every run",
        "- tracking reward: the mean private reward r_i (eq. 9) per agent and step, whatever "
        "the training reward; time: the run's training wall seconds (the final evaluation "
        "included)",
        "- the yardsticks do not learn; each is run once per cell and has no training time: "
        "the consensus law (distributed, the control-theory yardstick) and the MPC (a "
        "receding-horizon planner that sees every agent's and the target's true state, the "
        "ceiling no distributed policy is promised to reach; `docs/algorithms.md`)",
        "",
    ]


def _invocation_line(meta: dict, out: Path) -> str:
    """One ``reproduce`` of this folder. Each ran with ``--out`` naming this folder, shown
    relative to the repository when it lies in it (older records hold absolute paths)."""
    command = meta["command"]
    if (inside := repository_relative(out)) is not None:
        command = with_option_value(command, "--out", inside)
    status = meta.get("status", "finished")  # older records were written at the end only
    if status == "finished":
        what = f"trained {meta['runs_trained']} run(s) in {meta['wall_seconds']:.0f} s"
    elif status == "started":
        what = "started and did not finish (stopped, or still running)"
    else:
        what = f"{status} after {meta['wall_seconds']:.0f} s"
    return (
        f"- `{command}`: {meta['budget']}; {what} on {meta['machine']}, {meta['jobs']} run(s) "
        f"at a time, {meta['threads']} torch thread(s) each"
    )


def _tables_markdown(t3: dict, rewards: list[str], t4: dict, graphs: list[str]) -> list[str]:
    lines = []
    if rewards:
        lines += ["## Table 3: N = 3 (paper-n3)", "", *_table3_markdown(t3, rewards), ""]
        names = {reward: REWARDS[reward] for reward in rewards}
        lines += [*YARDSTICK_NOTE, *_yardstick_markdown(t3, rewards, names), ""]
    if graphs:
        lines += [
            "## Table 4: N = 5, graphs A1-A4, POSG reward",
            "",
            "E(r) and D(r): mean and variance over a run's 1000 evaluation episodes of the "
            "episode's tracking reward; each cell summarises them over seeds. The paper gives "
            "one pair per method.",
            "",
            *_table4_markdown(t4, graphs),
            "",
            *YARDSTICK_NOTE,
            *_yardstick_markdown(t4, graphs, {g: g[-2:].upper() for g in graphs}),
            "",
        ]
    return lines


YARDSTICK_NOTE = [
    "Against the yardsticks: each cell's mean tracking reward over the consensus law's "
    "(÷ consensus; rewards are costs, so below 1 is better than the law) and its share of "
    "the margin from the law to the full-information MPC, (R − R_consensus) / "
    "(R_MPC − R_consensus): 1 at the MPC, negative below the law.",
    "",
]


def _figures_markdown(figures: list[Path]) -> list[str]:
    lines = ["## Figures", ""]
    for path in figures:
        lines += [f"![{path.stem}](figures/{path.name})", ""]
    missing = sorted(set(FIGURES.values()) - {p.name for p in figures})
    if missing:
        lines += [f"Not drawn (the grid has no runs for them): {', '.join(missing)}", ""]
    return lines


def _marl_eval_notes(marl_eval: dict, left_out: list[str]) -> list[str]:
    lines = []
    if left_out:
        lines += [
            "Left out of `marl_eval.json`, whose data check wants the same runs of every "
            "algorithm on every task of a block:",
            "",
        ]
        lines += [f"- {entry}" for entry in left_out] + [""]
    problems = marl_eval_problems(marl_eval)
    if problems:
        lines += ["marl-eval's data check would refuse `marl_eval.json`:", ""]
        lines += [f"- {problem}" for problem in problems] + [""]
    return lines


FILES_NOTE = [
    "Files: `table3.csv`, `table4.csv`, `tables.json` (the tables), `marl_eval.json` "
    "(per-run evaluation episodes in the marl-eval layout), `runs/` (the run folders), "
    "`policies/` (each run's final policy, with its config). "
    "`mad3pg plot DIR` redraws all of this from `runs/`.",
    "",
]
