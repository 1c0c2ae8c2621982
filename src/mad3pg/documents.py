"""Reading a user's YAML (or JSON) file: a sweep, a ``--config``. What a hostile or careless
file can do is refused in one line naming the file: aliases (so a "billion laughs" bomb cannot
expand), duplicate keys (the last one would win silently), nesting deeper than a config ever
is, files larger than one could mean, and YAML syntax errors (with line and column).
"""

from __future__ import annotations

from pathlib import Path

MAX_BYTES = 1 << 20  # a sweep or a config is a few kB
MAX_DEPTH = 32  # a config.json nests 3 deep


def read_document(path: str | Path, what: str) -> object:
    """The YAML document in ``path``; ``what`` names it in errors (``--config run.yaml``)."""
    import yaml

    path = Path(path)
    if path.stat().st_size > MAX_BYTES:
        raise ValueError(f"{what}: {path.stat().st_size:,} bytes, more than a config holds")

    class Loader(yaml.SafeLoader):
        depth = 0

        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                raise ValueError(f"{what}: YAML aliases (*name) are not accepted")
            Loader.depth += 1
            try:
                if Loader.depth > MAX_DEPTH:
                    raise ValueError(f"{what}: nested deeper than {MAX_DEPTH} levels")
                return super().compose_node(parent, index)
            finally:
                Loader.depth -= 1

        def construct_mapping(self, node, deep=False):
            keys = [self.construct_object(key, deep=True) for key, _ in node.value]
            repeated = sorted({str(k) for k in keys if keys.count(k) > 1})
            if repeated:
                raise ValueError(f"{what}: the key(s) {', '.join(repeated)} appear twice")
            return super().construct_mapping(node, deep=deep)

    try:
        return yaml.load(path.read_text(), Loader=Loader)  # noqa: S506 - a SafeLoader
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise ValueError(f"{what}: not YAML: {error.problem}{where}") from None
    except yaml.YAMLError as error:
        raise ValueError(f"{what}: not YAML: {str(error).splitlines()[0]}") from None
    except TypeError as error:  # an unhashable key, such as a mapping used as a key
        raise ValueError(f"{what}: {error}") from None
