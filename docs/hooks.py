"""MkDocs hook: serve the repository's result pages (``results/``, ``benchmarks/results/``)
in the site, at the paths the docs pages link them by (``../results/scaling.md``), so that
one link works on the code host and in the site, and a broken one fails ``--strict``."""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File, InclusionLevel

# files outside docs/ that the pages link to, as globs relative to the repository root
OUTSIDE = (
    "results/*.md",
    "results/*.png",
    "results/robustness/robustness.md",
    "results/robustness/robustness.png",
    "results/reproduction/report.md",
    "results/reproduction/figures/*.png",
    "benchmarks/results/*.md",
    "benchmarks/results/*.png",
)


def on_files(files, config):
    root = Path(config.config_file_path).parent
    docs = Path(config.docs_dir)
    for pattern in OUTSIDE:
        for path in sorted(root.glob(pattern)):
            relative = path.relative_to(root).as_posix()
            page = File(
                Path("..", relative).as_posix(),  # how docs/*.md link it: ../results/...
                src_dir=str(docs),
                dest_dir=config.site_dir,
                use_directory_urls=config.use_directory_urls,
                # a path starting with '.' is excluded by default
                inclusion=InclusionLevel.INCLUDED,
            )
            dest = relative
            if relative.endswith(".md"):
                stem = relative[: -len(".md")]
                dest = f"{stem}/index.html" if config.use_directory_urls else f"{stem}.html"
            page.dest_uri = dest
            files.append(page)
    return files
