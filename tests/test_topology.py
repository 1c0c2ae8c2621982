import json
import math

import pytest

from mad3pg.topology import FAMILIES, PRESETS, Topology, TopologyError, family, resolve_topology


@pytest.mark.parametrize(
    "A, B, message",
    [
        ([[0, 0], [1, 0], [0, 1]], [1, 0], "square"),
        ([[0, 0, 0], [1, 0], [0, 1, 0]], [1, 0, 0], "row 1 (agent 1) has 2 entries"),
        ([[0, 0], [1, 0]], [1, 0, 0], "B must have N = 2 entries"),
        ([[0, 0], [-1, 0]], [1, 0], "A[1][0] = -1.0: link weights must be non-negative"),
        ([[0, 0], [math.nan, 0]], [1, 0], "A[1][0] = nan: a link weight must be 0 or between"),
        ([[0, 0], [math.inf, 0]], [1, 0], "A[1][0] = inf: a link weight must be 0 or between"),
        ([[0, 0], [1, 1]], [1, 0], "A[1][1] = 1.0: the diagonal of A must be zero"),
        ([[0, 0], [1, 0]], [1, -1], "B[1] = -1.0"),
        ([[0, 0], [1, 0]], [1, math.nan], "B[1] = nan"),
        ([[0, 0], [1, 0]], [0, 0], "no tracker is linked to the target"),
        ([[0, 0, 0], [1, 0, 0], [0, 0, 0]], [1, 0, 0], "agent 2 has no directed path"),
        ([[0, 1], [1, 0]], [0, 0], "no tracker is linked to the target"),
        ([], [], "A is empty"),
        ([[0, "x"], [1, 0]], [1, 0], "every weight must be a number"),
    ],
)
def test_each_validity_rule_fires_with_its_message(A, B, message):
    with pytest.raises(TopologyError, match=None) as error:
        Topology(A, B)
    assert message in str(error.value)


def test_a_cycle_cut_off_from_the_target_is_refused():
    # agents 1 and 2 listen to each other, but neither to 0 nor to the target
    with pytest.raises(TopologyError, match="agent 1 has no directed path"):
        Topology([[0, 0, 0], [0, 0, 1], [0, 1, 0]], [1, 0, 0])


def test_a_valid_weighted_graph_passes():
    topology = Topology([[0, 0, 0.5], [2.0, 0, 0], [0, 0, 0]], [0, 0, 1])
    assert topology.neighbours(0) == [2]
    assert topology.neighbours(1) == [0]
    assert topology.neighbours(2) == []
    assert [topology.sees_target(i) for i in range(3)] == [False, False, True]


def test_paper_graphs_read_as_in_the_paper():
    n3 = resolve_topology("paper-n3")  # 1 ← T, 2 ← 1, 3 ← 2 (1-based)
    assert [n3.neighbours(i) for i in range(3)] == [[], [0], [1]]
    assert n3.B == (1.0, 0.0, 0.0)
    # A1..A4: agent 1 listens to agent 2, 3, 4, 5; the rest is the chain 2 ← 3 ← 4 ← 5 ← T
    for k, first in zip(range(1, 5), (1, 2, 3, 4)):
        graph = resolve_topology(f"paper-n5-a{k}")
        assert [graph.neighbours(i) for i in range(5)] == [[first], [2], [3], [4], []]
        assert graph.B == (0.0, 0.0, 0.0, 0.0, 1.0)
    assert len(PRESETS) == 5


@pytest.mark.parametrize("kind", FAMILIES)
@pytest.mark.parametrize("n", [1, 2, 5, 9])
def test_generated_families_are_valid_for_any_size(kind, n):
    graph = resolve_topology(f"{kind}-{n}")
    assert graph.num_agents == n and graph.name == f"{kind}-{n}"


def test_family_shapes():
    assert [family("chain", 4).neighbours(i) for i in range(4)] == [[], [0], [1], [2]]
    assert [family("star", 4).neighbours(i) for i in range(4)] == [[], [0], [0], [0]]
    assert [family("tree", 5).neighbours(i) for i in range(5)] == [[], [0], [0], [1], [1]]
    assert [family("ring", 4).neighbours(i) for i in range(4)] == [[1, 3], [0, 2], [1, 3], [0, 2]]
    assert family("complete", 3).neighbours(1) == [0, 2]
    assert family("chain", 3).A == resolve_topology("paper-n3").A


def test_json_file_round_trip(tmp_path):
    path = tmp_path / "graph.json"
    path.write_text(json.dumps({"A": [[0, 0], [1, 0]], "B": [1, 0]}))
    graph = resolve_topology(str(path))
    assert graph.neighbours(1) == [0] and graph.name == "graph"
    (tmp_path / "again.json").write_text(json.dumps(graph.to_json()))
    assert Topology.from_json(tmp_path / "again.json").A == graph.A


def test_bad_json_files_are_refused_with_the_reason(tmp_path):
    with pytest.raises(TopologyError, match="does not exist"):
        resolve_topology(str(tmp_path / "missing.json"))
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(TopologyError, match="not valid JSON"):
        resolve_topology(str(tmp_path / "bad.json"))
    (tmp_path / "keys.json").write_text('{"A": [[0]]}')
    with pytest.raises(TopologyError, match="keys A and B"):
        resolve_topology(str(tmp_path / "keys.json"))


def test_unknown_names_are_refused():
    with pytest.raises(TopologyError, match="unknown topology 'paper-n4'"):
        resolve_topology("paper-n4")
    with pytest.raises(TopologyError, match="positive number of trackers"):
        resolve_topology("ring-0")


@pytest.mark.parametrize(
    "name, n, degrees",
    [
        ("grid-3x3", 9, (2, 4)),
        ("grid-1x5", 5, (1, 2)),
        ("grid-10x10", 100, (2, 4)),
        ("geometric-50", 50, (3, 6)),
        ("geometric-100", 100, (3, 7)),
        ("geometric-100-s5", 100, (3, 6)),
    ],
)
def test_large_families_validate_with_their_documented_degrees(name, n, degrees):
    graph = resolve_topology(name)  # the constructor validates (a path to the target, ...)
    degree = [len(graph.neighbours(i)) for i in range(n)]
    assert graph.num_agents == n and graph.name == name
    assert (min(degree), max(degree)) == degrees
    assert graph.B[0] > 0 and sum(b > 0 for b in graph.B) == 1  # tracker 0 sees the target
    assert all(graph.A[i][j] == graph.A[j][i] for i in range(n) for j in range(n))  # undirected


def test_grid_is_the_4_neighbour_lattice():
    grid = resolve_topology("grid-2x3")  # 0 1 2 / 3 4 5
    assert [grid.neighbours(i) for i in range(6)] == [
        [1, 3],
        [0, 2, 4],
        [1, 5],
        [0, 4],
        [1, 3, 5],
        [2, 4],
    ]


def test_geometric_graphs_are_fixed_by_size_and_seed():
    assert resolve_topology("geometric-30").A == resolve_topology("geometric-30").A
    assert resolve_topology("geometric-30").A != resolve_topology("geometric-30-s1").A
    with pytest.raises(TopologyError, match="grid-RxC"):
        resolve_topology("grid-3")
