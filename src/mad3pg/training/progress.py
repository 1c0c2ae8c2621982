"""Live progress of long work: one run (``train``) and a grid of runs (``reproduce``,
``sweep``), as a tqdm bar on a terminal and as plain lines elsewhere (CI, logs).

A grid's runs execute in worker processes or Ray tasks, which tell the driver nothing until
they end. Each run appends a row per episode to its folder's ``metrics.csv`` every round, so
the driver reads how far each has come from there every few seconds: no channel between
processes, and the same on every backend (Ray's workers write to storage the driver sees).
"""

from __future__ import annotations

import contextlib
import heapq
import statistics
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

POLL_SECONDS = 2.0  # how often the driver reads the running runs' metrics.csv
STATUS_SECONDS = 20.0  # a plain status line at least this often (and when a run starts)


def duration(seconds: float) -> str:
    """``45 s``, ``12 min``, ``1.5 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class EpisodeCounter:
    """The episodes a run folder's ``metrics.csv`` holds (its last row's first field), read
    incrementally: only the bytes appended since the last call."""

    def __init__(self, path: Path) -> None:
        self.path, self.offset, self.episodes, self.tail = path, 0, 0, b""

    def read(self) -> int | None:
        """Episodes so far; None while the file does not exist."""
        try:
            with open(self.path, "rb") as file:
                size = file.seek(0, 2)
                if size < self.offset:  # rewritten (a resume trims it): read it again
                    self.offset, self.episodes, self.tail = 0, 0, b""
                file.seek(self.offset)
                chunk = self.tail + file.read()
                self.offset = size
        except FileNotFoundError:
            return None
        *lines, self.tail = chunk.split(b"\n")  # the tail: a row not yet complete
        for line in reversed(lines):
            first = line.split(b",", 1)[0]
            if first.isdigit():  # not the header
                self.episodes = int(first)
                break
        return self.episodes

    def written_since(self, wall_time: float) -> bool:
        try:
            return self.path.stat().st_mtime >= wall_time
        except FileNotFoundError:
            return False


@dataclass(frozen=True)
class Plan:
    """A run of the grid as the driver sees it before it runs."""

    folder: Path
    episodes: int
    cost: float
    """Relative cost of the whole run (the catalogue's cost per agent-episode × agents ×
    episodes): finished runs' seconds per unit of it give the others' time."""


def makespan(running: Sequence[float], queued: Sequence[float], workers: int) -> float:
    """Seconds until the last run ends when the running runs need ``running`` seconds more
    and the queued ones, started in order on the first free worker, need ``queued``."""
    free = list(running) + [0.0] * max(0, workers - len(running))
    heapq.heapify(free)
    for load in queued:
        heapq.heappush(free, heapq.heappop(free) + load)
    return max(free, default=0.0)


class Progress:
    """The grid's live progress: a line per finished or failed run, and between them the
    episodes of each running run, the runs done and left, and the time left (from the
    finished runs' measured seconds per unit of cost, with their spread)."""

    def __init__(
        self,
        total: int,
        jobs: int,
        log: Callable[[str], object],
        plans: Sequence[Plan] = (),
        *,
        every: float = STATUS_SECONDS,
        bar: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total, self.jobs, self.log, self.every, self.clock = total, jobs, log, every, clock
        self.plans = {plan.folder.name: plan for plan in plans}
        self.counters = {name: EpisodeCounter(p.folder / "metrics.csv")
                         for name, p in self.plans.items()}  # fmt: skip
        self.done: list[dict] = []
        self.failed: list[str] = []
        self.seconds: dict[str, float] = {}  # finished runs' measured seconds
        self.ended: set[str] = set()
        self.running: dict[str, int] = {}  # name -> episodes so far
        self.started, self.wall_started = clock(), time.time()
        self.last_line = self.started
        self.lock = threading.Lock()
        on_terminal = log is print and sys.stdout.isatty()
        self.bar = self._make_bar() if (on_terminal if bar is None else bar) else None

    def _make_bar(self) -> tqdm | None:
        episodes = sum(plan.episodes for plan in self.plans.values())
        if not episodes:
            return None
        return tqdm(total=episodes, unit="ep", dynamic_ncols=True,
                    bar_format="{desc} {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} ep "
                               "[{elapsed}]{postfix}")  # fmt: skip

    def _write(self, line: str) -> None:
        if self.bar is not None:
            self.bar.write(line)
        else:
            self.log(line)

    def report(self, name: str, result: dict | None, error: BaseException | None = None) -> None:
        with self.lock:
            self.ended.add(name)
            self.running.pop(name, None)
            if error:
                self.failed.append(name)
                what = f"failed: {type(error).__name__}: {error}"
            else:
                assert result is not None  # a run that raised nothing returned its eval.json
                self.done.append(result)
                self.seconds[name] = max(result["seconds"], result.get("wall_seconds", 0.0))
                what = f"tracking reward {result['tracking_reward']:.4f}, {result['seconds']:.0f} s"
            left = self.total - len(self.done) - len(self.failed)
            elapsed = self.clock() - self.started
            self._write(
                f"[{len(self.done)} done, {min(self.jobs, left)} running, {len(self.failed)} "
                f"failed of {self.total}] {name}: {what} (elapsed {duration(elapsed)}; "
                f"{self.time_left()})"
            )
            self._refresh_bar()

    def poll(self) -> None:
        """Read the runs' episodes; a status line when a run has started or ``every`` passed."""
        with self.lock:
            began = False
            for name, counter in self.counters.items():
                if name in self.ended:
                    continue
                episodes = counter.read()
                if episodes is None or not counter.written_since(self.wall_started - 1):
                    continue  # queued, or still building its env and learner
                began |= name not in self.running
                self.running[name] = episodes
            now, busy = self.clock(), len(self.ended) < self.total
            if self.bar is not None:
                self._refresh_bar()
            elif busy and (began or now - self.last_line >= self.every):
                self.last_line = now
                self.log(self.status())

    def status(self) -> str:
        finished = len(self.done) + len(self.failed)
        queued = self.total - finished - len(self.running)
        runs = self._running_runs()
        return (
            f"progress: {len(self.done)} of {self.total} runs done, {len(self.running)} running, "
            f"{queued} queued, {len(self.failed)} failed" + (f"; {runs}" if runs else "")
            + f"; elapsed {duration(self.clock() - self.started)}; {self.time_left()}"
        )  # fmt: skip

    def _running_runs(self) -> str:
        return ", ".join(f"{name} {episodes}/{self.plans[name].episodes} ep"
                         for name, episodes in self.running.items())  # fmt: skip

    def time_left(self) -> str:
        if len(self.ended) >= self.total:
            return "no run left"
        rates = [seconds / self._cost(name) for name, seconds in self.seconds.items()]
        if not rates:
            return "time left: no run finished yet"
        rate = statistics.fmean(rates)
        eta = makespan(*self._loads(rate), workers=self.jobs)
        if len(rates) == 1:
            return f"about {duration(eta)} left (from 1 finished run; no spread yet)"
        spread = eta * statistics.stdev(rates) / rate  # one run's relative spread
        return f"about {duration(eta)} left (±{duration(spread)}, from {len(rates)} finished runs)"

    def _cost(self, name: str) -> float:
        plan = self.plans.get(name)
        return plan.cost if plan else 1.0

    def _loads(self, rate: float) -> tuple[list[float], list[float]]:
        """Seconds still needed by the running runs and by the queued ones, in order."""
        if not self.plans:  # no costs known: every run left as long as the finished ones
            return [], [rate] * (self.total - len(self.done) - len(self.failed))
        running, queued = [], []
        for name, plan in self.plans.items():
            if name in self.ended:
                continue
            if name in self.running:
                left = 1 - self.running[name] / plan.episodes
                running.append(rate * plan.cost * max(left, 0.0))
            else:
                queued.append(rate * plan.cost)
        return running, queued

    def _refresh_bar(self) -> None:
        if self.bar is None:
            return
        finished = sum(self.plans[n].episodes for n in self.ended if n in self.plans)
        self.bar.n = finished + sum(self.running.values())
        self.bar.set_description_str(f"{len(self.done)}/{self.total} runs", refresh=False)
        runs = f" ({self._running_runs()})" if self.running else ""
        self.bar.set_postfix_str(f"{len(self.running)} running{runs}; {self.time_left()}")

    @contextlib.contextmanager
    def watching(self, seconds: float = POLL_SECONDS) -> Iterator[Progress]:
        """Poll in a background thread while the runs execute."""
        stop = threading.Event()
        period = min(seconds, self.every)

        def watch() -> None:
            while not stop.wait(period):
                self.poll()

        thread = threading.Thread(target=watch, name="mad3pg-progress", daemon=True)
        thread.start()
        try:
            yield self
        finally:
            stop.set()
            thread.join()
            if self.bar is not None:
                self.bar.close()


class RunProgress:
    """One run's progress (``train``; ``tune-law``'s search): a tqdm bar on a terminal, else
    a plain line at least every ``every`` seconds (CI logs), or nothing."""

    def __init__(self, total: int, initial: int, desc: str, show: bool | None,
                 every: float = STATUS_SECONDS, clock: Callable[[], float] = time.monotonic,
                 log: Callable[[str], object] = print, unit: str = "ep",
                 noun: str = "episode") -> None:  # fmt: skip
        on_terminal = sys.stderr.isatty()  # where tqdm draws
        self.bar = tqdm(total=total, initial=initial, unit=unit, desc=desc,
                        disable=not (on_terminal if show is None else show))  # fmt: skip
        self.plain = show is None and not on_terminal
        self.total, self.initial, self.desc, self.every = total, initial, desc, every
        self.clock, self.log, self.noun = clock, log, noun
        self.started = self.last_line = clock()

    def update(self, episode: int, **postfix: object) -> None:
        self.bar.update(episode - self.bar.n)
        self.bar.set_postfix(postfix)
        now = self.clock()
        if self.plain and (now - self.last_line >= self.every or episode >= self.total):
            self.last_line = now
            self.log(self.line(episode, postfix))

    def line(self, episode: int, postfix: dict) -> str:
        elapsed = self.clock() - self.started
        rate = (episode - self.initial) / elapsed if elapsed > 0 else 0.0
        left = f"about {duration((self.total - episode) / rate)} left" if rate else ""
        shown = ", ".join(f"{key} {value}" for key, value in postfix.items())
        shown = f", {shown}" if shown else ""
        return (f"{self.desc}: {self.noun} {episode}/{self.total}{shown}; "
                f"elapsed {duration(elapsed)}" + (f", {left}" if left else ""))  # fmt: skip

    def __enter__(self) -> RunProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.bar.close()
