"""A repository script (``experiments/``, ``benchmarks/``) loaded as a module by its path, for
the tests that call its functions: scripts are not part of the package."""

import importlib.util
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).parents[1]


def load_script(relative: str) -> ModuleType:
    """``relative`` to the repository root, e.g. ``experiments/exploration_noise.py``."""
    path = ROOT / relative
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
