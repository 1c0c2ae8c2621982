"""Sweep and --config files: whatever a file holds, it loads or is refused in one line."""

import time

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mad3pg.cli import main
from mad3pg.documents import read_document

BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{n}: &{n} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
    for p, n in zip("abcdefgh", "bcdefghi")
)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        (BOMB, "aliases (*name) are not accepted"),
        ("algo: ppo\nalgo: dqn\n", "the key(s) algo appear twice"),
        ("a:\n" + "".join("  " * k + f"  k{k}:\n" for k in range(40)), "nested deeper than 32"),
        ("a: [1, 2\nb: 3\n", "not YAML: "),
        ("? {a: 1}\n: 2\n", "unhashable"),
    ],
    ids=["alias bomb", "duplicate key", "deep", "syntax", "mapping as key"],
)
def test_a_hostile_file_is_one_line_fast(tmp_path, text, problem):
    path = tmp_path / "f.yaml"
    path.write_text(text)
    started = time.perf_counter()
    with pytest.raises(ValueError) as caught:
        read_document(path, "f.yaml")
    assert problem in str(caught.value) and "\n" not in str(caught.value)
    assert time.perf_counter() - started < 1.0


def test_a_syntax_error_names_its_line(tmp_path):
    path = tmp_path / "f.yaml"
    path.write_text("algo: ppo\nseed: [1, 2\nepisodes: 3\n")
    with pytest.raises(ValueError, match=r"\(line \d+, column \d+\)"):
        read_document(path, "f.yaml")


@pytest.mark.parametrize("text", ["out: 5\ngrid: {seed: [0]}\n", "out: [a]\ngrid: {seed: [0]}\n"])
def test_a_sweep_whose_out_is_not_a_name_is_refused(tmp_path, capsys, text):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    assert main(["sweep", str(path), "--dry-run"]) == 2
    assert "out must be a folder name" in capsys.readouterr().err


OPTION_NAMES = st.sampled_from(
    [
        "algo",
        "seed",
        "episodes",
        "lr",
        "lr_actor",
        "topology",
        "env",
        "learner",
        "paper_hparams",
        "preset",
        "num_envs",
        "reward",
    ]
)
VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**20), 10**20) | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=6,
)
DOCUMENTS = st.text(max_size=200) | st.dictionaries(OPTION_NAMES, VALUES, max_size=4).map(
    lambda d: yaml.safe_dump(d)
)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(DOCUMENTS)
def test_any_document_as_a_config_loads_or_is_refused_in_one_line(tmp_path_factory, capsys, text):
    """capsys is read out per example, so each sees only its own output."""
    path = tmp_path_factory.mktemp("c") / "run.yaml"
    path.write_text(text)
    started = time.perf_counter()  # the commands' modules are loaded (the tests above)
    code = main(["train", "--config", str(path), "--print-config"])
    out, err = capsys.readouterr()
    assert time.perf_counter() - started < 5.0  # a bomb or a deep document would take minutes
    assert code in (0, 2)
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and err.startswith("mad3pg train: error:")
