"""Safe writes into run and report folders: one writer per folder, atomic rewrites,
no write through a symlink, strict reads of the row files, checksummed checkpoints.

Why each rule: a second writer interleaves rows; a rewrite killed half-way empties the file;
a symlink planted where a run file should be redirects a write outside the folder; a row cut
by a kill must be told apart from a corrupt one.
"""

from __future__ import annotations

import csv
import errno
import fcntl
import hashlib
import io
import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import BinaryIO

LOCK_NAME = ".lock"


class RunFileError(ValueError):
    """A run file that is missing, malformed, corrupt, locked or a symlink."""


def refuse_symlink(path: Path) -> None:
    """Refuse a symlink where a file of ours should be (writes never follow one)."""
    if path.is_symlink():
        raise RunFileError(f"{path} is a symlink; run and report files must be real files")


def _write_fd(path: Path, flags: int) -> int:
    refuse_symlink(path)
    try:
        return os.open(path, flags | os.O_WRONLY | os.O_NOFOLLOW, 0o644)
    except OSError as error:
        if error.errno == errno.ELOOP:  # made a symlink since the check
            raise RunFileError(f"{path} is a symlink; run files must be real files") from None
        raise


def _write_temporary(path: Path, write: Callable[[BinaryIO], None]) -> Path:
    """``path.tmp`` written through ``write(file)`` and fsynced; the caller renames it."""
    path = Path(path)
    refuse_symlink(path)
    temporary = path.with_name(path.name + ".tmp")
    if temporary.is_symlink():
        temporary.unlink()
    try:
        with os.fdopen(_write_fd(temporary, os.O_CREAT | os.O_TRUNC), "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
    except OSError as error:  # a half-written temporary is of no use to anyone: removed
        temporary.unlink(missing_ok=True)
        if error.errno in (errno.ENOSPC, errno.EDQUOT):
            raise RunFileError(
                f"no space left on the device writing {path} (its old version, if any, is "
                "intact); free some space, then resume or rerun"
            ) from None
        raise
    return temporary


def atomic_write_with(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Write ``path.tmp``, fsync, then rename it over ``path``: a kill leaves the old file or
    the new one, never half of one."""
    os.replace(_write_temporary(path, write), path)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    atomic_write_with(path, lambda file: file.write(data))


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def append_text(path: Path, text: str) -> None:
    """Append to a run file (created if absent), never through a symlink."""
    fd = _write_fd(Path(path), os.O_CREAT | os.O_APPEND)
    with os.fdopen(fd, "w", newline="") as file:
        file.write(text)


def csv_text(rows: Sequence[Sequence]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    return buffer.getvalue()


def json_text(data: object, where: str) -> str:
    """Strict JSON (no NaN or Infinity, which are not JSON), the offending file named."""
    try:
        return json.dumps(data, indent=2, allow_nan=False) + "\n"
    except ValueError:
        raise RunFileError(f"{where}: the result holds NaN or infinity; nothing written") from None


# -- strict reads ----------------------------------------------------------------------------
def _complete_lines(path: Path) -> list[str]:
    """The file's lines that end in a newline; a last line without one was cut by a kill."""
    refuse_symlink(path)
    text = path.read_text()
    lines = text.split("\n")
    return lines[:-1]  # the piece after the last newline: "" or a cut line


def read_table(path: Path) -> tuple[list[str], list[list[str]]]:
    """(the header, ``read_rows``) of a CSV run file, whatever its header."""
    lines = _complete_lines(path)
    header = next(csv.reader(lines[:1]), [])
    return header, read_rows(path, header)


def read_rows(path: Path, columns: list[str] | tuple[str, ...] | None = None) -> list[list[str]]:
    """The complete rows of a CSV run file whose header must be ``columns`` (None: whatever
    header it has): every row has one number per column and its first column (the episode)
    increases. A cut last row is dropped; anything else malformed is an error naming the
    file and the line."""
    lines = _complete_lines(path)
    header = next(csv.reader(lines[:1]), None)
    columns = header if columns is None and header else columns
    if not lines or header != list(columns or ()):
        raise RunFileError(f"{path}, line 1: expected the header {','.join(columns)}")
    rows, previous = [], 0
    for number, line in enumerate(lines[1:], start=2):
        row = next(csv.reader([line]), [])
        if len(row) != len(columns):
            raise RunFileError(
                f"{path}, line {number}: {len(row)} fields where {len(columns)} are expected"
            )
        try:
            episode = int(row[0])
            for value in row[1:]:
                float(value)
        except ValueError:
            raise RunFileError(f"{path}, line {number}: a field is not a number") from None
        if episode <= previous:
            raise RunFileError(f"{path}, line {number}: episode {episode} after episode {previous}")
        rows.append(row)
        previous = episode
    return rows


def read_json_lines(path: Path) -> list[dict]:
    """The complete lines of a JSON-lines run file, each an object with an increasing
    ``episode``. A cut last line is dropped; a malformed one is an error naming the line."""
    records, previous = [], 0
    for number, line in enumerate(_complete_lines(path), start=1):
        try:
            record = json.loads(line)
            episode = record["episode"]
        except (json.JSONDecodeError, TypeError, KeyError):
            raise RunFileError(
                f"{path}, line {number}: not a JSON object with an episode"
            ) from None
        if not isinstance(episode, int) or episode <= previous:
            raise RunFileError(f"{path}, line {number}: episode {episode!r} after {previous}")
        records.append(record)
        previous = episode
    return records


def trim_rows(path: Path, columns, last_episode: int, expected_rows: int | None = None) -> None:
    """Rewrite a CSV run file (atomically) with the rows up to ``last_episode``; with
    ``expected_rows``, a file that holds fewer rows up to there has a gap: an error."""
    kept = [row for row in read_rows(path, columns) if int(row[0]) <= last_episode]
    if expected_rows is not None and len(kept) != expected_rows:
        raise RunFileError(
            f"{path}: {len(kept)} rows up to episode {last_episode} where the checkpoint "
            f"needs {expected_rows}; the file has a gap"
        )
    atomic_write_text(path, csv_text([list(columns), *kept]))


def trim_json_lines(path: Path, last_episode: int) -> None:
    kept = [r for r in read_json_lines(path) if r["episode"] <= last_episode]
    atomic_write_text(path, "".join(json.dumps(record) + "\n" for record in kept))


# -- checksums -------------------------------------------------------------------------------
def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def checksum_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def write_checksummed(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """``atomic_write_with`` plus a SHA-256 sidecar. Order: the new file under ``path.tmp``,
    then its checksum, then the rename; a kill between the last two leaves a checksum that
    matches ``path.tmp``, which ``verify_checksum`` then completes."""
    temporary = _write_temporary(path, write)
    atomic_write_text(checksum_path(Path(path)), sha256_of(temporary) + "\n")
    os.replace(temporary, path)


def verify_checksum(path: Path) -> None:
    """Refuse a file whose SHA-256 differs from its sidecar's (or that has none)."""
    path = Path(path)
    refuse_symlink(path)
    sidecar = checksum_path(path)
    if not sidecar.exists():
        raise RunFileError(f"{path} has no checksum ({sidecar.name}); refusing to load it")
    expected = sidecar.read_text().strip()
    if sha256_of(path) == expected:
        return
    temporary = path.with_name(path.name + ".tmp")
    if temporary.exists() and not temporary.is_symlink() and sha256_of(temporary) == expected:
        os.replace(temporary, path)  # killed between the checksum and the rename
        return
    raise RunFileError(
        f"{path} does not match its checksum in {sidecar.name}: the file is corrupt or was "
        "changed; refusing to resume from it"
    )


# -- one writer per folder -------------------------------------------------------------------
class FolderLock:
    """An exclusive lock on a folder (``fcntl.flock`` on ``FOLDER/.lock``), released when the
    process ends, however it ends. A second writer is refused with the holder's pid."""

    def __init__(self, folder: Path) -> None:
        self.path = Path(folder) / LOCK_NAME
        self._fd: int | None = None
        self.acquired = False  # ever held by this object

    def __enter__(self) -> FolderLock:
        fd = _write_fd(self.path, os.O_CREAT)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            with open(self.path) as file:
                holder = file.read().strip() or "unknown"
            os.close(fd)
            raise RunFileError(
                f"{self.path.parent} is in use by another process (pid {holder}); wait for it "
                "to end, or stop it"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd, self.acquired = fd, True
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing releases the lock
            self._fd = None
