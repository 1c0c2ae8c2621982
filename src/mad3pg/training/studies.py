"""What the long studies of ``experiments/`` share: a run trained (or resumed) to its end in
its folder, its compact record, and a study's runs a few at a time.

A study is a list of ordinary ``mad3pg train`` runs. Each finished run leaves a record of a
few kilobytes (``write_record``) that the repository keeps, so a study resumes from a fresh
clone: a run with a record is done, a run with a checkpoint resumes, any other starts. A run
longer than a session can be parked (``park``): its resumable state, packed into one archive
the repository keeps until the run finishes, unpacked on the next machine (``unpark``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tarfile
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import TypeVar

from mad3pg.files import FolderLock, RunFileError
from mad3pg.training.records import CURVE_ROWS, binned_curve
from mad3pg.training.run_folder import RUN_FILES, read_checkpoint

Run = TypeVar("Run")
RECORD_FILES = ("config.json", "evaluations.csv")


def cli() -> str:
    """The ``mad3pg`` command installed beside this Python."""
    return str(Path(sys.executable).parent / "mad3pg")


def train_to_end(folder: Path, fresh_command: Callable[[], list[str]]) -> None:
    """Nothing if the run in ``folder`` has its ``eval.json``; ``--resume`` from its
    checkpoint (every option comes from the folder); else ``fresh_command()``, over a start
    that died before its first checkpoint with ``--overwrite``. One thread, no progress bar
    (the study reports per run). RuntimeError with the end of train's stderr if it fails."""
    if (folder / "eval.json").exists():
        return
    if (folder / "checkpoint.pt").exists():
        command = [cli(), "train", "--resume", "--out", str(folder)]
    else:
        command = fresh_command() + (["--overwrite"] if folder.exists() else [])
    run_cli([*command, "--threads", "1", "--no-progress"], folder.name)


def run_cli(command: list[str], name: str) -> None:
    """Run a ``mad3pg`` command to its end; RuntimeError naming ``name`` with the last 2000
    characters of its stderr if it fails."""
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"{name} failed:\n{done.stderr[-2000:]}")


def write_record(
    folder: Path, record: Path, curve_rows: int = CURVE_ROWS, extra: Iterable[str] = ()
) -> None:
    """The compact record of the finished run in ``folder``: its config and evaluations, the
    ``extra`` files it has, its last policy snapshot as ``actor.pt``, its training curve in
    ``curve_rows`` bins, and last its ``eval.json``, whose presence marks the record whole."""
    record.mkdir(parents=True, exist_ok=True)
    for name in (*RECORD_FILES, *extra):
        if name in RECORD_FILES or (folder / name).exists():
            shutil.copyfile(folder / name, record / name)
    policies = sorted((folder / "policies").glob("episode_*.pt"))
    if policies:  # a fixed controller saves none
        shutil.copyfile(policies[-1], record / "actor.pt")
    (record / "curve.csv").write_text(binned_curve(folder / "metrics.csv", curve_rows))
    shutil.copyfile(folder / "eval.json", record / "eval.json")


# what a resumed run reads: its files but the final evaluation, the checksum, the snapshots
PARKED_FILES = (*(name for name in RUN_FILES if name != "eval.json"), "checkpoint.pt.sha256")


def park(folder: Path, archive: Path) -> int:
    """Pack the unfinished run in ``folder`` (files and ``policies/``, under the folder's lock,
    so never while it trains) into the gzipped tar ``archive``, replacing an older one of the
    same run. -> the checkpoint's episode. RunFileError if there is nothing to park."""
    if (folder / "eval.json").exists():
        raise RunFileError(f"{folder} holds a finished run: its record is what to keep")
    if not (folder / "checkpoint.pt").exists():
        raise RunFileError(f"{folder} has no checkpoint to park")
    with FolderLock(folder):
        names = [n for n in PARKED_FILES if (folder / n).exists()]
        names += [f"policies/{p.name}" for p in sorted(folder.glob("policies/episode_*.pt"))]
        archive.parent.mkdir(parents=True, exist_ok=True)
        partial = archive.with_name(archive.name + ".tmp")
        with tarfile.open(partial, "w:gz") as tar:
            for name in names:
                tar.add(folder / name, arcname=name)
        os.replace(partial, archive)
    return checkpoint_episode(folder)


def checkpoint_episode(folder: Path) -> int:
    """The episode a run folder's checkpoint was written at (its metrics' rows past it are
    dropped on resume)."""
    return int(read_checkpoint(folder, "cpu")["episode"])


def unpark(archive: Path, folder: Path) -> bool:
    """Unpack ``archive`` into ``folder`` if it exists and the folder holds neither a
    checkpoint nor a finished run (a newer state on this machine wins). -> unpacked."""
    if not archive.exists() or any((folder / n).exists() for n in ("checkpoint.pt", "eval.json")):
        return False
    folder.mkdir(parents=True, exist_ok=True)
    with FolderLock(folder), tarfile.open(archive) as tar:
        for member in tar.getmembers():  # our own archive, but checked: plain files inside
            inside = not (Path(member.name).is_absolute() or ".." in Path(member.name).parts)
            if not (member.isfile() and inside):
                raise RunFileError(f"{archive} holds {member.name!r}, not a run file")
        tar.extractall(folder)
    return True


def run_all(
    runs: list[Run],
    execute: Callable[[Run], None],
    jobs: int,
    after_each: Callable[[], None] = lambda: None,
) -> list[str]:
    """``execute`` each run, ``jobs`` at a time (threads, each waiting on a process of its
    own), ``after_each`` as each finishes, so a short run behind a long one is reported
    without waiting for it; a run that raises RuntimeError is left to a rerun while the
    others go on. -> the failures' messages."""
    failed = []
    with ThreadPoolExecutor(jobs) as pool:
        for future in as_completed([pool.submit(execute, run) for run in runs]):
            try:
                future.result()
            except RuntimeError as error:
                failed.append(str(error))
                print(error, flush=True)
            after_each()
    return failed
