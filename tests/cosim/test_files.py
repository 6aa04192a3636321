"""Writing through a staged file: a failure leaves the target as it was and nothing behind."""
from __future__ import annotations

import pytest

from cosim.files import replaced_atomically


def test_success_replaces_the_target(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with replaced_atomically(target) as staged:
        assert staged.parent == tmp_path and staged != target
        staged.write_text("new")
        assert target.read_text() == "old"  # not replaced before the block ends
    assert target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_failure_keeps_the_target_and_removes_the_staged_file(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with replaced_atomically(target) as staged:
            staged.write_text("half")
            raise RuntimeError("disk full")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]
