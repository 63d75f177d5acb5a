"""Files written as one unit under a folder lock (`publish`), and bounded reads of untrusted files."""

from __future__ import annotations

import os
import threading
import time

import pytest

from egotraj_bench.publish import folder_lock, publish, read_bounded


def test_publish_renames_every_file_or_none_and_the_last_one_last(tmp_path):
    first, last = tmp_path / "a.npz", tmp_path / "a.json"
    publish([(first, b"one"), (last, b"two")])
    assert first.read_bytes() == b"one" and last.read_bytes() == b"two"
    with pytest.raises(FileExistsError):
        publish([(first, b"other"), (last, b"other")], exclusive=True)
    assert first.read_bytes() == b"one" and last.read_bytes() == b"two"  # the loser replaced nothing
    publish([(first, b"new"), (last, b"new")])
    assert first.read_bytes() == last.read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "a.npz"]  # no temporary file left


def test_a_publish_waits_for_the_folder_lock(tmp_path):
    target = tmp_path / "r.json"
    done = threading.Event()
    refused = []

    def other_run():
        try:
            publish([(target, b"late")], exclusive=True)
        except FileExistsError as exc:
            refused.append(exc)
        done.set()

    with folder_lock(tmp_path):
        thread = threading.Thread(target=other_run)
        thread.start()
        time.sleep(0.3)
        assert not done.is_set() and not target.exists()  # blocked while this run holds the folder
        target.write_bytes(b"first")  # this run's record, written while it holds the lock
    thread.join(10)
    assert target.read_bytes() == b"first" and refused  # the other run found it and renamed nothing


def test_bounded_reads_refuse_fifos_devices_and_large_files_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    with pytest.raises(OSError, match="is a FIFO, not a regular file"):
        read_bounded(fifo, 100)
    zero = tmp_path / "zero.json"
    zero.symlink_to("/dev/zero")
    with pytest.raises(OSError, match="is a device, not a regular file"):
        read_bounded(zero, 100)
    big = tmp_path / "big.json"
    big.write_bytes(b"x" * 101)
    with pytest.raises(OSError, match="holds 101 bytes, more than the 100"):
        read_bounded(big, 100)
    assert read_bounded(big, 101) == b"x" * 101
