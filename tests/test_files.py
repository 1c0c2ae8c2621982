"""The safe-write primitives of ``mad3pg.files`` one by one: an atomic rewrite reaches the disk
before it replaces the old file and never touches the old file in place, the row files refuse
an episode given twice, and a left-over ``.tmp`` checkpoint is promoted only when it is the one
its checksum names."""

import errno
import os

import pytest

from mad3pg.files import (
    RunFileError,
    atomic_write_text,
    atomic_write_with,
    checksum_path,
    read_json_lines,
    read_rows,
    sha256_of,
    verify_checksum,
    write_checksummed,
)


def test_an_atomic_write_is_fsynced_before_it_replaces_the_old_file(tmp_path, monkeypatch):
    # durability: the new bytes are on disk (fsync) before the rename makes them the file, so
    # a power cut cannot leave an empty file under the old name; the fsynced file (its inode)
    # is the one that ends up at the path, and at that moment the path still reads the old text
    path = tmp_path / "eval.json"
    path.write_text("old\n")
    synced = []
    fsync = os.fsync

    def spy(fd):
        synced.append((os.fstat(fd).st_ino, path.read_text()))
        return fsync(fd)

    monkeypatch.setattr(os, "fsync", spy)
    atomic_write_text(path, "new\n")
    assert path.read_text() == "new\n"
    assert synced == [(path.stat().st_ino, "old\n")]


def test_a_write_killed_half_way_leaves_the_old_file_whole(tmp_path):
    # atomicity: the new text goes to FILE.tmp and is renamed over FILE, so the old file is
    # never opened for writing: a kill mid-write leaves it as it was, and a hard link to it
    # (the old inode) keeps the old bytes even after a successful rewrite
    path = tmp_path / "metrics.csv"
    path.write_text("episode,reward\n1,-0.5\n")
    old = tmp_path / "old-inode"
    os.link(path, old)

    def killed(file):
        file.write(b"episode,rew")
        raise KeyboardInterrupt  # the kill, half-way through the write

    with pytest.raises(KeyboardInterrupt):
        atomic_write_with(path, killed)
    assert path.read_text() == "episode,reward\n1,-0.5\n"
    atomic_write_text(path, "episode,reward\n")
    assert path.read_text() == "episode,reward\n"
    assert old.read_text() == "episode,reward\n1,-0.5\n"  # replaced by a rename, not rewritten
    assert not (tmp_path / "metrics.csv.tmp").exists()


def test_an_episode_given_twice_is_refused_in_the_row_files(tmp_path):
    # the first column must strictly increase: a repeated episode is a row appended twice
    # (two writers, or a resume that did not trim), never a valid file
    table = tmp_path / "metrics.csv"
    table.write_text("episode,reward\n1,-0.5\n2,-0.4\n2,-0.4\n")
    with pytest.raises(RunFileError, match="line 4: episode 2 after episode 2"):
        read_rows(table, ["episode", "reward"])
    table.write_text("episode,reward\n1,-0.5\n2,-0.4\n3,-0.4\n")
    assert [row[0] for row in read_rows(table, ["episode", "reward"])] == ["1", "2", "3"]
    lines = tmp_path / "evaluations.jsonl"
    lines.write_text('{"episode": 4}\n{"episode": 4}\n')
    with pytest.raises(RunFileError, match="line 2: episode 4 after 4"):
        read_json_lines(lines)


def test_a_left_over_tmp_checkpoint_is_promoted_only_if_its_hash_is_the_recorded_one(tmp_path):
    path = tmp_path / "checkpoint.pt"
    write_checksummed(path, lambda file: file.write(b"the checkpoint"))
    assert checksum_path(path).read_text().strip() == sha256_of(path)
    path.write_bytes(b"a corrupt checkpoint")
    stray = tmp_path / "checkpoint.pt.tmp"
    stray.write_bytes(b"some other checkpoint")  # not the one the checksum names
    with pytest.raises(RunFileError, match="does not match its checksum"):
        verify_checksum(path)
    assert path.read_bytes() == b"a corrupt checkpoint"  # nothing promoted
    assert stray.read_bytes() == b"some other checkpoint"
    stray.write_bytes(b"the checkpoint")  # a kill between the checksum and the rename
    verify_checksum(path)
    assert path.read_bytes() == b"the checkpoint" and not stray.exists()


def test_a_full_disk_leaves_the_old_file_and_no_temporary_and_names_the_file(tmp_path):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(b"the old checkpoint")

    def fills_the_disk(file):
        file.write(b"half of a new one")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(RunFileError, match=f"no space left on the device writing {path}"):
        atomic_write_with(path, fills_the_disk)
    assert path.read_bytes() == b"the old checkpoint"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_json_lines_trim_to_an_episode_and_a_first_episode_of_one_is_read(tmp_path):
    from mad3pg.files import trim_json_lines

    path = tmp_path / "evaluations.jsonl"
    path.write_text('{"episode": 1}\n{"episode": 2, "r": [1]}\n{"episode": 3}\n')
    assert [r["episode"] for r in read_json_lines(path)] == [1, 2, 3]
    trim_json_lines(path, 2)
    assert path.read_text() == '{"episode": 1}\n{"episode": 2, "r": [1]}\n'


def test_checksum_refusals_name_the_file_and_the_sidecar(tmp_path):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(b"state")
    with pytest.raises(RunFileError) as error:
        verify_checksum(path)
    assert str(error.value) == (
        f"{path} has no checksum (checkpoint.pt.sha256); refusing to load it"
    )  # fmt: skip
    write_checksummed(path, lambda file: file.write(b"state"))
    path.write_bytes(b"other")
    with pytest.raises(RunFileError) as error:
        verify_checksum(path)
    assert str(error.value) == (
        f"{path} does not match its checksum in checkpoint.pt.sha256: the file is corrupt or "
        "was changed; refusing to resume from it"
    )
