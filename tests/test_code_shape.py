"""The shape the style guide asks of the package: no function holds two ideas (past about 60
lines it does), and the training loop stays one idea's room."""

import ast
from pathlib import Path

import mad3pg

SOURCE = Path(mad3pg.__file__).parent
LONGEST_FUNCTION = 60


def test_no_function_in_the_package_is_over_60_lines():
    long = []
    for path in sorted(SOURCE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > LONGEST_FUNCTION:
                    long.append(f"{path.relative_to(SOURCE)}:{node.lineno} {node.name} ({lines})")
    assert not long, "split these: " + ", ".join(long)


def test_the_training_loop_is_under_400_lines():
    assert len((SOURCE / "training" / "loop.py").read_text().splitlines()) < 400
