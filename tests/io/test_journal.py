"""The journal's write: atomic, durable, and not lost to a state directory moved away under it."""

from __future__ import annotations

import json

import pytest

from plc_ctrl.io import journal


def test_a_write_that_landed_in_a_directory_moved_away_is_written_again(tmp_path, monkeypatch):
    state = tmp_path / "state"
    real_fsync_dir = journal._fsync_dir
    moved = []

    def move_away_once(directory):
        real_fsync_dir(directory)
        if not moved:  # a careless cleanup between the rename and the next write
            moved.append(directory.rename(tmp_path / "gone"))

    monkeypatch.setattr(journal, "_fsync_dir", move_away_once)
    journal.write_journal_body(state, {"seq": 7})
    assert moved and json.loads((state / journal.JOURNAL_NAME).read_text()) == {"seq": 7}
    assert (tmp_path / "gone" / journal.JOURNAL_NAME).exists()  # the first write went with it


def test_a_directory_that_keeps_vanishing_is_an_error_not_a_claimed_write(tmp_path, monkeypatch):
    state = tmp_path / "state"
    real_fsync_dir = journal._fsync_dir
    gone = iter(range(100))

    def move_away_always(directory):
        real_fsync_dir(directory)
        directory.rename(tmp_path / f"gone{next(gone)}")

    monkeypatch.setattr(journal, "_fsync_dir", move_away_always)
    with pytest.raises(FileNotFoundError, match="keeps vanishing"):
        journal.write_journal_body(state, {"seq": 8})
