"""Communication graphs ``G = (N, E, A)`` and target links ``B`` (paper §2.1).

``A[i][j] > 0`` iff agent ``i`` receives agent ``j``'s information (rows are receivers);
``B[i] > 0`` iff tracker ``i`` sees the target. Agents are numbered from 0 here, from 1 in the
paper.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

# Weights scale eq. (8)'s readouts in float32: a positive weight lies in [MIN, MAX], far from
# float32's underflow (a link that would read as 0) and overflow, far around any sensible graph.
MIN_WEIGHT = 1e-6
MAX_WEIGHT = 1e6


class TopologyError(ValueError):
    """A graph that breaks one of the validity rules."""


@dataclass(frozen=True)
class Topology:
    """A validated communication graph over N trackers and one target."""

    A: tuple[tuple[float, ...], ...]
    """N×N adjacency weights; ``A[i][j] > 0`` iff agent i listens to agent j."""
    B: tuple[float, ...]
    """N target-link weights (the diagonal of the paper's B); ``B[i] > 0`` iff i sees the target."""
    name: str = "custom"
    """A label for logs and figures."""

    def __post_init__(self) -> None:
        A, B = _validated(self.A, self.B)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)

    @property
    def num_agents(self) -> int:
        return len(self.B)

    def neighbours(self, i: int) -> list[int]:
        """N_i: the agents whose information agent ``i`` receives, in increasing order."""
        return [j for j, weight in enumerate(self.A[i]) if weight > 0]

    def sees_target(self, i: int) -> bool:
        return self.B[i] > 0

    def adjacency(self, device: torch.device | str = "cpu") -> torch.Tensor:
        """A as a tensor.  # [N, N]"""
        return torch.tensor(self.A, dtype=torch.float32, device=device)

    def target_links(self, device: torch.device | str = "cpu") -> torch.Tensor:
        """diag(B) as a tensor.  # [N]"""
        return torch.tensor(self.B, dtype=torch.float32, device=device)

    def to_json(self) -> dict:
        return {"name": self.name, "A": [list(row) for row in self.A], "B": list(self.B)}

    @classmethod
    def from_json(cls, path: str | Path) -> Topology:
        """Load ``{"A": [[...]], "B": [...]}`` (B is the list of diagonal entries)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise TopologyError(f"topology file {str(path)!r} does not exist") from None
        except (OSError, UnicodeDecodeError) as error:  # a folder, unreadable, not text
            raise TopologyError(f"topology file {str(path)!r} cannot be read: {error}") from None
        except (json.JSONDecodeError, RecursionError) as error:
            raise TopologyError(f"topology file {str(path)!r} is not valid JSON: {error}") from None
        if not isinstance(data, dict) or "A" not in data or "B" not in data:
            raise TopologyError(
                f"topology file {str(path)!r} must hold an object with keys A and B"
            )
        return cls(data["A"], data["B"], name=str(data.get("name", path.stem)))


def _validated(A: object, B: object) -> tuple[tuple[tuple[float, ...], ...], tuple[float, ...]]:
    rows = _as_rows(A)
    n = len(rows)
    if n == 0:
        raise TopologyError("A is empty: a graph needs at least one tracker")
    for i, row in enumerate(rows):
        if len(row) != n:
            raise TopologyError(
                f"A must be a square N×N matrix: it has {n} rows but row {i} "
                f"(agent {i}) has {len(row)} entries"
            )
    weights = _as_vector(B)
    if len(weights) != n:
        raise TopologyError(f"B must have N = {n} entries, one per tracker; got {len(weights)}")
    for i, row in enumerate(rows):
        for j, weight in enumerate(row):
            if not abs(weight) <= MAX_WEIGHT or 0 < abs(weight) < MIN_WEIGHT:
                raise TopologyError(
                    f"A[{i}][{j}] = {weight}: a link weight must be 0 or between "
                    f"{MIN_WEIGHT:g} and {MAX_WEIGHT:g} (agent {i})"
                )
            if weight < 0:
                raise TopologyError(
                    f"A[{i}][{j}] = {weight}: link weights must be non-negative (agent {i})"
                )
        if row[i] != 0:
            raise TopologyError(
                f"A[{i}][{i}] = {row[i]}: the diagonal of A must be zero "
                f"(agent {i} cannot link to itself)"
            )
    for i, weight in enumerate(weights):
        if not (weight == 0 or MIN_WEIGHT <= weight <= MAX_WEIGHT):
            raise TopologyError(
                f"B[{i}] = {weight}: a target-link weight must be 0 or between "
                f"{MIN_WEIGHT:g} and {MAX_WEIGHT:g} (agent {i})"
            )
    if not any(weight > 0 for weight in weights):
        raise TopologyError(
            "no tracker is linked to the target: B needs at least one positive entry"
        )
    cut_off = _agents_without_path(rows, weights)
    if cut_off:
        raise TopologyError(
            f"agent {cut_off[0]} has no directed path of links to the target "
            f"(all such agents: {cut_off})"
        )
    return tuple(tuple(row) for row in rows), tuple(weights)


def _as_rows(A: object) -> list[list[float]]:
    if isinstance(A, torch.Tensor):
        A = A.tolist()
    elif hasattr(A, "tolist"):  # numpy arrays
        A = A.tolist()
    if not isinstance(A, Sequence) or isinstance(A, str):
        raise TopologyError(f"A must be an N×N matrix (a list of rows), got {type(A).__name__}")
    rows = []
    for i, row in enumerate(A):
        if not isinstance(row, Sequence) or isinstance(row, str):
            raise TopologyError(f"A must be an N×N matrix: row {i} is not a list of numbers")
        rows.append([_as_number(value, f"A[{i}]") for value in row])
    return rows


def _as_vector(B: object) -> list[float]:
    if hasattr(B, "tolist"):
        B = B.tolist()
    if not isinstance(B, Sequence) or isinstance(B, str):
        raise TopologyError(f"B must be a list of N numbers (the diagonal), got {type(B).__name__}")
    return [_as_number(value, "B") for value in B]


def _as_number(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TopologyError(f"{where} holds {value!r}: every weight must be a number")
    try:
        return float(value)
    except OverflowError:
        raise TopologyError(f"{where} holds a number too large for a weight") from None


def _agents_without_path(rows: list[list[float]], weights: list[float]) -> list[int]:
    """Trackers from which no chain of links leads to the target."""
    informed = {i for i, weight in enumerate(weights) if weight > 0}
    grew = True
    while grew:
        grew = False
        for i, row in enumerate(rows):
            if i not in informed and any(row[j] > 0 for j in informed):
                informed.add(i)
                grew = True
    return [i for i in range(len(rows)) if i not in informed]


def _from_listeners(n: int, listens_to: dict[int, list[int]], sees_target: list[int], name: str):
    A = [[0.0] * n for _ in range(n)]
    for i, sources in listens_to.items():
        for j in sources:
            A[i][j] = 1.0
    B = [1.0 if i in sees_target else 0.0 for i in range(n)]
    return Topology(A, B, name=name)


# The paper's graphs, row i listing whom agent i listens to (paper §4.3).
_N5_B = [0.0, 0.0, 0.0, 0.0, 1.0]
_N5_TAIL = [[0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1], [0, 0, 0, 0, 0]]
PRESETS: dict[str, tuple[list[list[float]], list[float]]] = {
    "paper-n3": ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [1.0, 0.0, 0.0]),
    "paper-n5-a1": ([[0, 1, 0, 0, 0], *_N5_TAIL], _N5_B),
    "paper-n5-a2": ([[0, 0, 1, 0, 0], *_N5_TAIL], _N5_B),
    "paper-n5-a3": ([[0, 0, 0, 1, 0], *_N5_TAIL], _N5_B),
    "paper-n5-a4": ([[0, 0, 0, 0, 1], *_N5_TAIL], _N5_B),
}

FAMILIES = ("chain", "star", "tree", "ring", "complete")


def family(kind: str, n: int) -> Topology:
    """A generated graph on ``n`` trackers in which tracker 0 sees the target.

    - ``chain``: a leader-follower line, ``0 ← T``, ``i ← i−1`` (paper-n3 is ``chain-3``);
    - ``star``: ``0 ← T`` and every other tracker listens to 0;
    - ``tree``: a binary tree rooted at 0, ``i ← (i−1)//2``;
    - ``ring``: an undirected cycle, ``i ↔ i±1 (mod n)``;
    - ``complete``: everyone listens to everyone.
    """
    if not isinstance(n, int) or n < 1:
        raise TopologyError(f"a {kind} graph needs a positive number of trackers, got {n!r}")
    others = range(1, n)
    if kind == "chain":
        listens = {i: [i - 1] for i in others}
    elif kind == "star":
        listens = {i: [0] for i in others}
    elif kind == "tree":
        listens = {i: [(i - 1) // 2] for i in others}
    elif kind == "ring":
        listens = {i: sorted({(i - 1) % n, (i + 1) % n} - {i}) for i in range(n)}
    elif kind == "complete":
        listens = {i: [j for j in range(n) if j != i] for i in range(n)}
    else:
        raise TopologyError(f"unknown graph family {kind!r}; choose one of {', '.join(FAMILIES)}")
    return _from_listeners(n, listens, [0], name=f"{kind}-{n}")


def grid(rows: int, columns: int) -> Topology:
    """A 2-D lattice ``grid-RxC``: tracker ``r·C + c`` listens to its 4 lattice neighbours
    (up, down, left, right; 2 to 4 of them), and tracker 0, a corner, sees the target."""
    if not all(isinstance(k, int) and k >= 1 for k in (rows, columns)):
        raise TopologyError(f"a grid needs positive rows and columns, got {rows}x{columns}")
    listens = {}
    for r in range(rows):
        for c in range(columns):
            cells = [(r - 1, c), (r, c - 1), (r, c + 1), (r + 1, c)]
            listens[r * columns + c] = sorted(
                a * columns + b for a, b in cells if 0 <= a < rows and 0 <= b < columns
            )
    return _from_listeners(rows * columns, listens, [0], name=f"grid-{rows}x{columns}")


GEOMETRIC_NEIGHBOURS = 3


def geometric(n: int, seed: int = 0, k: int = GEOMETRIC_NEIGHBOURS) -> Topology:
    """A seeded random geometric graph ``geometric-N`` (``geometric-N-sS`` for seed S): N points
    uniform in the unit square; i and j are linked both ways when either is among the other's
    k = 3 nearest; while the graph is in pieces, the closest pair of points between the piece
    holding tracker 0 and the rest is linked. Tracker 0 sees the target. The graph depends on
    (N, seed) alone, so it is fixed for a run; degrees are at least min(k, N − 1) and stay
    small as N grows (tests/test_topology.py states them for N = 50 and 100)."""
    if not isinstance(n, int) or n < 1:
        raise TopologyError(f"a geometric graph needs a positive number of trackers, got {n!r}")
    points = torch.rand(n, 2, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    distance = torch.cdist(points, points)  # [N, N]
    distance.fill_diagonal_(math.inf)
    nearest = distance.topk(min(k, n - 1), dim=1, largest=False).indices  # [N, k]
    linked = torch.zeros(n, n, dtype=torch.bool)
    linked[torch.arange(n)[:, None], nearest] = True
    linked |= linked.T.clone()
    while True:
        reached = _reachable(linked, 0)  # [N] bool
        if reached.all():
            break
        gap = distance[reached][:, ~reached]  # closest pair across the cut
        a, b = divmod(int(gap.argmin()), gap.shape[1])
        i, j = int(reached.nonzero()[a]), int((~reached).nonzero()[b])
        linked[i, j] = linked[j, i] = True
    listens = {i: linked[i].nonzero().flatten().tolist() for i in range(n)}
    name = f"geometric-{n}" if seed == 0 else f"geometric-{n}-s{seed}"
    return _from_listeners(n, listens, [0], name=name)


def _reachable(linked: torch.Tensor, start: int) -> torch.Tensor:
    reached = torch.zeros(linked.shape[0], dtype=torch.bool)
    reached[start] = True
    while True:
        grown = reached | linked[reached].any(dim=0)
        if torch.equal(grown, reached):
            return reached
        reached = grown


def preset(name: str) -> Topology:
    if name not in PRESETS:
        raise TopologyError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    A, B = PRESETS[name]
    return Topology(A, B, name=name)


def resolve_topology(spec: str | Path | Topology) -> Topology:
    """A ``Topology`` from itself, a preset name, a family name like ``ring-6``, or a JSON path."""
    if isinstance(spec, Topology):
        return spec
    if isinstance(spec, Path) or str(spec).endswith(".json"):
        return Topology.from_json(spec)
    if not isinstance(spec, str):
        raise TopologyError(f"topology must be a name, a JSON path or a Topology, got {spec!r}")
    if spec in PRESETS:
        return preset(spec)
    match = re.fullmatch(r"([a-z]+)-(\d+)", spec)
    if match and match.group(1) in FAMILIES:
        return family(match.group(1), int(match.group(2)))
    if match := re.fullmatch(r"grid-(\d+)x(\d+)", spec):
        return grid(int(match.group(1)), int(match.group(2)))
    if match := re.fullmatch(r"geometric-(\d+)(?:-s(\d+))?", spec):
        return geometric(int(match.group(1)), int(match.group(2) or 0))
    families = [f + "-N" for f in FAMILIES] + ["grid-RxC", "geometric-N", "geometric-N-sS"]
    raise TopologyError(
        f"unknown topology {spec!r}: use a preset ({', '.join(PRESETS)}), "
        f"a family with a size ({', '.join(families)}) or a .json file"
    )
