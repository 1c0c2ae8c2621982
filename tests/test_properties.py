"""Property-based tests (Hypothesis): any graph JSON and any action input either works or is
refused with the library's own error types, never a crash of another kind.

Graphs (SPEC §2): every route from a JSON object to an env (a ``.json`` file through
``TrackingEnv``/``resolve_topology``, and ``Topology(A, B, name=...)`` on the parsed dict) is
checked against an oracle written from the SPEC's validity rules: a valid graph gives an env
that resets and steps with finite numbers, an invalid one a ``TopologyError``.

Actions (``TrackingEnv.step``): a valid step, or a ``ValueError``/``TypeError`` that leaves
the env untouched and usable.

The inputs these properties first found broken (complex, sparse, grad-carrying or
small-integer actions; huge, tiny or deeply nested graph numbers) are pinned as explicit cases
at the end of the file.
"""

import json
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mad3pg import Topology, TrackingEnv
from mad3pg import topology as topology_module
from mad3pg.topology import TopologyError

# the library's bounds on a positive weight (SPEC §2 sets none; ours keep float32 readouts exact)
MAX_WEIGHT = topology_module.MAX_WEIGHT
MIN_WEIGHT = topology_module.MIN_WEIGHT

PROPERTY = settings(
    max_examples=100,
    deadline=None,
    database=None,  # no .hypothesis/ folder in the repository
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# ---------------------------------------------------------------------------------------
# Graphs
# ---------------------------------------------------------------------------------------

# Finite weights up to this size (beyond MAX_WEIGHT they must be refused); JSON integers past
# float range are pinned as explicit cases below.
SAFE_WEIGHT = 1e300
INT_LIMIT = 2**63

non_negative = st.one_of(
    st.sampled_from([0, 0.0, 1, 1.0, 0.5, 2.5, 1e-300, SAFE_WEIGHT]),
    st.floats(min_value=0, max_value=SAFE_WEIGHT),
    st.integers(min_value=0, max_value=INT_LIMIT),
)
positive = st.one_of(
    st.sampled_from([1, 1.0, 0.25, 3.5, 1e-30, SAFE_WEIGHT]),
    st.floats(min_value=1e-30, max_value=SAFE_WEIGHT),
    st.integers(min_value=1, max_value=INT_LIMIT),
)
odd_weight = st.one_of(
    st.one_of(  # negative
        st.floats(min_value=-SAFE_WEIGHT, max_value=-1e-300),
        st.floats(min_value=-1, max_value=0, exclude_max=True),
        st.integers(min_value=-INT_LIMIT, max_value=-1),
    ),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.one_of(  # not a number
        st.booleans(),
        st.none(),
        st.text(max_size=2),
        st.lists(st.integers(0, 2), max_size=2),
        st.dictionaries(st.text(max_size=1), st.integers(0, 1), max_size=1),
    ),
)
any_weight = st.one_of(non_negative, non_negative, positive, odd_weight)
json_value = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.text(max_size=3))

MUTATIONS = (
    "entry",  # one A entry replaced by anything (a self-loop when i = j)
    "self_loop",
    "b_entry",
    "b_zero",  # nobody sees the target
    "cut",  # a tracker hears nobody and does not see the target
    "ragged",  # a row one entry short or long: non-square
    "rows",  # a row dropped or added: non-square
    "b_length",
    "a_not_matrix",
    "b_not_vector",
    "a_3d",
    "empty",
    "random",  # A and B of random shapes and contents
)


@st.composite
def graph_objects(draw):
    """A parsed graph JSON: mostly {"A": ..., "B": ...}, valid or broken in random ways."""
    n = draw(st.integers(1, 6))
    # a valid start: every tracker but one listens to an earlier one, which sees the target
    A = [[0.0] * n for _ in range(n)]
    for i in range(1, n):
        A[i][draw(st.integers(0, i - 1))] = draw(positive)
    for _ in range(draw(st.integers(0, n))):  # extra links, asymmetric, maybe zero
        i, j = draw(st.integers(0, n - 1)), draw(st.integers(0, n - 1))
        if i != j:
            A[i][j] = draw(non_negative)
    B = [draw(positive)] + [draw(st.one_of(st.just(0), non_negative)) for _ in range(n - 1)]
    order = draw(st.permutations(range(n)))  # relabel: the target is not always seen by 0
    A = [[A[order[i]][order[j]] for j in range(n)] for i in range(n)]
    B = [B[order[i]] for i in range(n)]
    for _ in range(draw(st.sampled_from([0, 0, 1, 1, 1, 2, 3]))):  # 2/7 left valid
        mutation = draw(st.sampled_from(MUTATIONS + 3 * ("entry",) + ("b_entry",)))
        matrix = isinstance(A, list) and all(isinstance(row, list) for row in A)
        i = draw(st.integers(0, n - 1))
        if mutation == "entry" and matrix and i < len(A) and A[i]:
            j = draw(st.integers(0, len(A[i]) - 1))
            j = (i + 1) % len(A[i]) if j == i else j  # off the diagonal: see self_loop
            A[i][j] = draw(st.one_of(odd_weight, positive))
        elif mutation == "self_loop" and matrix and i < len(A) and i < len(A[i]):
            A[i][i] = draw(positive)
        elif mutation == "b_entry" and isinstance(B, list) and B:
            B[min(i, len(B) - 1)] = draw(st.one_of(odd_weight, non_negative))
        elif mutation == "b_zero" and isinstance(B, list):
            B = [0.0] * len(B)
        elif mutation == "cut" and matrix and isinstance(B, list) and i < min(len(A), len(B)):
            A[i] = [0.0] * n
            B[i] = 0.0
        elif mutation == "ragged" and matrix and i < len(A):
            A[i] = A[i][:-1] if draw(st.booleans()) else [*A[i], draw(any_weight)]
        elif mutation == "rows" and matrix:
            A = A[:-1] if draw(st.booleans()) else [*A, [0.0] * n]
        elif mutation == "b_length" and isinstance(B, list):
            B = B[:-1] if draw(st.booleans()) else [*B, draw(non_negative)]
        elif mutation == "a_not_matrix":
            A = draw(st.one_of(json_value, st.lists(any_weight, max_size=3)))
        elif mutation == "b_not_vector":
            B = draw(st.one_of(json_value, st.lists(st.lists(non_negative, max_size=2))))
        elif mutation == "a_3d":
            A = [A]
        elif mutation == "empty":
            A, B = [], []
        elif mutation == "random":
            A = draw(st.lists(st.lists(any_weight, max_size=5), max_size=5))
            B = draw(st.lists(any_weight, max_size=5))
    data = {"A": A, "B": B}
    if draw(st.booleans()):
        data["name"] = draw(json_value)
    wrap = draw(st.sampled_from(["object"] * 8 + ["no_A", "no_B", "list", "scalar"]))
    if wrap == "no_A":
        del data["A"]
    elif wrap == "no_B":
        del data["B"]
    elif wrap == "list":
        return [A, B]
    elif wrap == "scalar":
        return draw(json_value)
    return data


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def spec_valid(data) -> bool:
    """SPEC §2, rule by rule: A square N×N (N ≥ 1), finite, non-negative (at most the
    library's MAX_WEIGHT, a positive one at least its MIN_WEIGHT), zero diagonal; B N such
    entries, at least one positive; a directed path of links from every tracker to the target."""
    if not isinstance(data, dict) or "A" not in data or "B" not in data:
        return False
    A, B = data["A"], data["B"]
    if not isinstance(A, list) or not A or not all(isinstance(row, list) for row in A):
        return False
    n = len(A)
    if any(len(row) != n or not all(_number(x) for x in row) for row in A):
        return False
    if not isinstance(B, list) or len(B) != n or not all(_number(x) for x in B):
        return False
    weights = [x for row in A for x in row] + B
    if any(not math.isfinite(x) or x < 0 or x > MAX_WEIGHT for x in weights):
        return False
    if any(0 < x < MIN_WEIGHT for x in weights):  # would read as 0 in float32
        return False
    if any(A[i][i] != 0 for i in range(n)) or not any(b > 0 for b in B):
        return False
    informed = {i for i in range(n) if B[i] > 0}
    while True:
        more = {i for i in range(n) if any(A[i][j] > 0 for j in informed)} - informed
        if not more:
            return len(informed) == n
        informed |= more


@pytest.fixture(scope="module")
def graph_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("graphs")


def check_env(env: TrackingEnv, data: dict, num_envs: int) -> None:
    """A valid env: the graph it holds is the JSON's, and it resets and steps finitely."""
    n = len(data["B"])
    assert env.topology.A == tuple(tuple(float(x) for x in row) for row in data["A"])
    assert env.topology.B == tuple(float(x) for x in data["B"])
    sizes = tuple(4 + 4 * (sum(x > 0 for x in data["A"][i]) + (data["B"][i] > 0)) for i in range(n))
    assert env.obs_sizes == sizes
    obs = env.reset(seed=0)
    assert obs.shape == (num_envs, n, max(sizes)) and torch.isfinite(obs).all()
    obs, rewards, _, _, info = env.step(torch.zeros(num_envs, n, 2))
    assert torch.isfinite(obs).all() and torch.isfinite(rewards).all()
    assert torch.isfinite(info["distance"]).all() and (rewards <= 0).all()


def _chain(**changes):
    """A valid asymmetric weighted graph, 0 ← 1 (0.5), 1 ← 2 (2), 2 ← T (1.5), changed."""
    data = {"A": [[0, 0.5, 0], [0, 0, 2], [0, 0, 0]], "B": [0, 0, 1.5], "name": "chain"}
    for key, (i, j, value) in changes.items():
        if key == "A":
            data["A"][i][j] = value
        else:
            data["B"][j] = value
    return data


@PROPERTY
@example(data=_chain(), num_envs=2)
@example(data={"A": [[0]], "B": [3]}, num_envs=1)
@example(data=_chain(), num_envs=0)
@example(data=_chain(A=(0, 2, -0.5)), num_envs=1)  # negative, not a link
@example(data=_chain(A=(1, 0, math.nan)), num_envs=1)
@example(data=_chain(B=(0, 0, math.inf)), num_envs=1)
@example(data=_chain(A=(1, 1, 0.5)), num_envs=1)  # self-loop
@example(data=_chain(A=(0, 1, True)), num_envs=1)
@example(data=_chain(A=(0, 1, None)), num_envs=1)
@example(data=_chain(A=(0, 1, 0)), num_envs=1)  # 0 is cut off from the target
@example(data=_chain(B=(0, 2, 0)), num_envs=1)  # nobody sees the target
@example(data={"A": [[0, 1], [0, 0], [0, 0]], "B": [0, 1, 1]}, num_envs=1)  # 3×2
@example(data={"A": [[0, 1], [0, 0]], "B": [0, 1, 1]}, num_envs=1)  # B too long
@example(data={"A": [[0, 1e30], [0, 0]], "B": [0, 2**63]}, num_envs=1)  # huge, still safe
@example(data={"B": [1]}, num_envs=1)
@given(
    data=graph_objects(),
    num_envs=st.one_of(st.integers(1, 3), st.sampled_from([0, -1, True, 2.0, None, "2"])),
)
def test_graph_json_gives_a_valid_env_or_a_topology_error(graph_dir, data, num_envs):
    path = graph_dir / "graph.json"
    path.write_text(json.dumps(data))  # NaN and ±inf as JSON's NaN / Infinity tokens
    valid_count = isinstance(num_envs, int) and not isinstance(num_envs, bool) and num_envs > 0
    valid = spec_valid(data)
    # the file route: a .json path, as the CLI and TrainConfig(topology=...) take it
    try:
        env = TrackingEnv(str(path), num_envs=num_envs)
    except TopologyError:
        assert not valid
    except ValueError:
        assert not valid_count  # only num_envs is refused with a plain ValueError
    else:
        assert valid and valid_count
        check_env(env, data, num_envs)
    # the parsed-dict route: Topology(A, B, name=...) as a run's config.json is loaded
    if isinstance(data, dict) and "A" in data and "B" in data:
        try:
            topology = Topology(data["A"], data["B"], name=str(data.get("name", "custom")))
        except TopologyError:
            assert not valid
        else:
            assert valid
            check_env(TrackingEnv(topology, num_envs=2), data, 2)


# ---------------------------------------------------------------------------------------
# Actions
# ---------------------------------------------------------------------------------------

E, N = 2, 3  # paper-n3, two copies
REAL_DTYPES = [torch.float16, torch.bfloat16, torch.float32, torch.float64]
INT_DTYPES = [torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64]
INT_DTYPES += [torch.uint16, torch.uint32, torch.uint64]
ALL_DTYPES = [*REAL_DTYPES, *INT_DTYPES, torch.bool, torch.complex64, torch.complex128]
CONTAINERS = ("tensor", "tensor", "numpy", "list", "strided")


@st.composite
def action_inputs(draw, right_shape, dtypes):
    """(the input passed to step, its values as a float64 or int64 tensor, its dtype)."""
    if draw(st.integers(0, 3)):
        shape = right_shape
    else:
        shape = tuple(draw(st.lists(st.integers(0, 4), max_size=4)))
    dtype = draw(st.sampled_from(dtypes))
    count = math.prod(shape)
    # mostly in-range values, then sometimes one odd value at one place: a single NaN or an
    # out-of-range move among valid ones is what a check that looks too little would miss
    odd_at = draw(st.integers(0, 2 * count)) if count else count  # ≥ count: none
    if dtype.is_floating_point or dtype.is_complex:
        usual = st.one_of(st.floats(-1, 1), st.sampled_from([0.0, 1.0, -1.0, 7.0, -1e300]))
        odd = st.one_of(st.floats(), st.sampled_from([math.nan, math.inf, -math.inf]))
        values = draw(st.lists(usual, min_size=count, max_size=count))
        exact = torch.tensor(values, dtype=torch.float64)
    elif dtype == torch.bool:
        values = draw(st.lists(st.booleans(), min_size=count, max_size=count))
        exact = torch.tensor(values, dtype=torch.bool)
    else:
        info = torch.iinfo(dtype)
        high = min(info.max, 2**63 - 1)
        usual = st.integers(0, 4)
        odd = st.one_of(st.sampled_from([-1, 5, 6]), st.integers(-(2**63), high))
        odd = odd.filter(lambda v: info.min <= v <= info.max)
        values = draw(st.lists(usual, min_size=count, max_size=count))
        exact = torch.tensor(values, dtype=torch.int64)
    if odd_at < count and dtype != torch.bool:
        exact[odd_at] = draw(odd)
    exact = exact.reshape(shape).to(dtype)
    if dtype.is_complex:
        exact = exact + 0.5j
    container = draw(st.sampled_from(CONTAINERS))
    if container == "numpy" and dtype != torch.bfloat16:
        given_input = exact.numpy()
    elif container == "list" and shape:
        given_input = exact.tolist()
    elif container == "strided":  # the same values in a non-contiguous tensor
        given_input = torch.stack([exact, exact], dim=-1)[..., 0]
    else:
        given_input = exact.clone()
    return given_input, exact, dtype


def fresh_env(**options) -> TrackingEnv:
    env = TrackingEnv("paper-n3", num_envs=E, **options)
    env.reset(seed=0)
    return env


def assert_refusal_left_env_alone(env: TrackingEnv, before: torch.Tensor) -> None:
    assert torch.equal(env.state, before) and env.t == 0 and not env.state.requires_grad
    zeros = torch.zeros(env.action_shape, dtype=torch.long if env.discrete else torch.float32)
    obs, *_ = env.step(zeros)  # still usable
    assert torch.isfinite(obs).all()


def continuous_outcome(actions, exact: torch.Tensor) -> None:
    """Continuous actions: a step equal to one with the values as float32 clipped to [-1, 1],
    or a ValueError/TypeError that changed nothing; NaN and wrong shapes must be refused."""
    env, twin = fresh_env(), fresh_env()
    before = env.state.clone()
    if exact.is_complex():  # complex actions are refused, never cut to their real part
        return refused(env, actions)
    with np.errstate(over="ignore", invalid="ignore"):  # 1e300 -> inf, then clipped
        as_float = exact.detach().to(torch.float64).numpy().astype(np.float32)
    must_refuse = tuple(exact.shape) != (E, N, 2) or bool(np.isnan(as_float).any())
    may_refuse = must_refuse or exact.dtype == torch.bool  # booleans: 0/1 or refused
    try:
        obs, rewards, *_ = env.step(actions)
    except (ValueError, TypeError):
        assert may_refuse, exact.dtype
        assert_refusal_left_env_alone(env, before)
        return
    assert not must_refuse, (exact.dtype, tuple(exact.shape))
    twin.step(torch.from_numpy(np.clip(as_float, -1.0, 1.0)))
    assert torch.equal(env.state, twin.state) and env.t == 1 and not env.state.requires_grad
    assert torch.isfinite(obs).all() and torch.isfinite(rewards).all()


def discrete_outcome(actions, exact: torch.Tensor) -> None:
    """Discrete actions: integers 0..4 of shape [E, N] step as the int64 moves would; any
    other input is a ValueError/TypeError that changed nothing."""
    env, twin = fresh_env(actions="discrete"), fresh_env(actions="discrete")
    before = env.state.clone()
    integral = not (exact.is_floating_point() or exact.is_complex() or exact.dtype == torch.bool)
    valid = tuple(exact.shape) == (E, N) and integral
    valid = valid and bool(((exact.long() >= 0) & (exact.long() <= 4)).all())  # uint16: no >=
    try:
        obs, *_ = env.step(actions)
    except (ValueError, TypeError):
        assert not valid, (exact.dtype, exact.tolist())
        assert_refusal_left_env_alone(env, before)
        return
    assert valid, (exact.dtype, tuple(exact.shape))
    twin.step(exact.to(torch.int64))
    assert torch.equal(env.state, twin.state) and torch.isfinite(obs).all()


def _case(values, dtype=None):
    exact = torch.tensor(values, dtype=dtype)
    return exact.clone(), exact, exact.dtype


ONE_NAN = [[[0.5, -0.2], [0.1, 0.0], [1.0, -1.0]], [[0.3, 0.3], [math.nan, 0.0], [0.0, 0.0]]]
CONTINUOUS_DTYPES = ALL_DTYPES
# integer dtypes twice as likely: they are the ones that may step
DISCRETE_DTYPES = ALL_DTYPES + [d for d in ALL_DTYPES if d in INT_DTYPES]


@PROPERTY
@example(case=_case(ONE_NAN))
@example(case=_case([[[7.0, -3.0]] * 3, [[math.inf, -math.inf]] * 3]))  # clipped
@example(case=_case([[[1, -2]] * 3] * 2))  # integers, clipped
@example(case=_case([[[0.5, 0.5]] * 3]))  # one copy short
@given(case=action_inputs((E, N, 2), CONTINUOUS_DTYPES))
def test_continuous_actions_step_or_are_refused(case):
    actions, exact, _ = case
    continuous_outcome(actions, exact)


@PROPERTY
@example(case=_case([[0, 1, 2], [3, 4, 5]]))  # one move past 4
@example(case=_case([[0, 1, 2], [3, -1, 4]]))
@example(case=_case([[0, 1, 2], [3, 4, 0]], torch.int32))
@example(case=_case([[0, 1, 2], [3, 4, 0]], torch.float32))
@example(case=_case([[True, False, True], [False, True, False]]))
@given(case=action_inputs((E, N), DISCRETE_DTYPES))
def test_discrete_actions_step_or_are_refused(case):
    actions, exact, _ = case
    discrete_outcome(actions, exact)


@pytest.mark.parametrize(
    "mode, actions",
    [
        ("continuous", None),
        ("continuous", "up"),
        ("continuous", 1.0),
        ("continuous", object()),
        ("discrete", "up"),
        ("discrete", 3),
    ],
)
def test_non_array_actions_are_refused(mode, actions):
    refused(fresh_env(actions=mode), actions)


def refused(env: TrackingEnv, actions) -> None:
    before = env.state.clone()
    with pytest.raises((ValueError, TypeError)):
        env.step(actions)
    assert_refusal_left_env_alone(env, before)


# ---------------------------------------------------------------------------------------
# Inputs that once crashed or were silently accepted: each case states the intended behaviour.
# ---------------------------------------------------------------------------------------


def _moves(dtype):
    return torch.tensor([[0, 1, 2], [3, 4, 0]]).to(dtype)


PINNED_ACTIONS = [
    # (mode, actions, intended: "refuse" or "step")
    pytest.param(
        "continuous",
        torch.full((E, N, 2), 0.5 + 0.5j, dtype=torch.complex64),
        "refuse",
        id="continuous-complex64"),
    pytest.param(
        "continuous",
        np.full((E, N, 2), 0.5 + 0.5j),
        "refuse",
        id="continuous-numpy-complex128"),
    pytest.param(
        "continuous",
        torch.full((E, N, 2), 0.5, requires_grad=True),
        "step",
        id="continuous-requires-grad"),
    pytest.param(
        "continuous",
        torch.full((E, N, 2), 0.5).to_sparse(),
        "refuse",
        id="continuous-sparse"),
    pytest.param("discrete", _moves(torch.uint8), "step", id="discrete-uint8"),
    pytest.param("discrete", _moves(torch.uint8).numpy(), "step", id="discrete-numpy-uint8"),
    pytest.param("discrete", _moves(torch.int8), "step", id="discrete-int8"),
    pytest.param("discrete", _moves(torch.int16), "step", id="discrete-int16"),
    pytest.param("discrete", _moves(torch.uint16), "step", id="discrete-uint16"),
    pytest.param("discrete", _moves(torch.uint32), "step", id="discrete-uint32"),
    pytest.param("discrete", _moves(torch.uint64), "step", id="discrete-uint64"),
    pytest.param("discrete", _moves(torch.complex64), "refuse", id="discrete-complex64"),
    pytest.param("discrete", _moves(torch.int64).to_sparse(), "refuse", id="discrete-sparse"),
    pytest.param("discrete", None, "refuse", id="discrete-None"),
    pytest.param("discrete", object(), "refuse", id="discrete-object"),
]  # fmt: skip


@pytest.mark.parametrize("mode, actions, intended", PINNED_ACTIONS)
def test_pinned_actions(mode, actions, intended):
    """Intended: integer moves of any integer dtype step as int64 ones do; actions that
    require grad step as their detached values; complex, sparse and non-array inputs are
    refused with a ValueError/TypeError that changes nothing."""
    if intended == "refuse":
        refused(fresh_env(actions=mode), actions)
        return
    exact = torch.as_tensor(actions).detach()
    if mode == "continuous":
        continuous_outcome(actions, exact)
    else:
        discrete_outcome(actions, exact)


def _graph_file(tmp_path, text: str) -> str:
    path = tmp_path / "graph.json"
    path.write_text(text)
    return str(path)


PINNED_GRAPHS = [
    pytest.param('{"A": [[0, 1%s], [0, 0]], "B": [0, 1]}' % ("0" * 400), id="A-int-beyond-float"),
    pytest.param('{"A": [[0, 1], [0, 0]], "B": [0, 1%s]}' % ("0" * 400), id="B-int-beyond-float"),
    pytest.param('{"A": [[0, 1e39], [0, 0]], "B": [0, 1]}', id="A-beyond-float32"),
    pytest.param('{"A": [[0, 1], [0, 0]], "B": [0, 1e300]}', id="B-beyond-float32"),
    pytest.param('{"A": [[0, 3e38], [0, 0]], "B": [0, 1]}', id="A-near-float32-max"),
    pytest.param('{"A": ' + "[" * 100_000 + "]" * 100_000 + ', "B": [1]}', id="deeply-nested"),
]


@pytest.mark.parametrize("text", PINNED_GRAPHS)
def test_pinned_graph_files(tmp_path, text):
    """Intended: a TopologyError, or an env that resets and steps with finite numbers."""
    try:
        env = TrackingEnv(_graph_file(tmp_path, text), num_envs=2)
    except TopologyError:
        return
    obs = env.reset(seed=0)
    obs_after, rewards, *_ = env.step(torch.zeros(2, env.num_agents, 2))
    assert torch.isfinite(obs).all() and torch.isfinite(obs_after).all()
    assert torch.isfinite(rewards).all()


def test_a_graph_file_that_is_not_text_is_a_topology_error_naming_it(tmp_path):
    path = tmp_path / "graph.json"
    path.write_bytes(b'\xff\xfe{"A": [[0]], "B": [1]}')
    with pytest.raises(TopologyError, match="graph.json"):
        TrackingEnv(str(path))


def test_a_weight_too_small_for_float32_is_refused_not_read_as_no_link():
    # 1e-320 > 0 would count as the only target link, yet it is 0 in the float32 readout
    with pytest.raises(TopologyError, match="B\\[0\\] = 1e-320: a target-link weight must be 0 or"):
        Topology([[0, 0], [1.0, 0]], [1e-320, 0])
