"""Write-then-rename: a reader finds the old file or the whole new one, never a part."""

from __future__ import annotations

import pytest

from pipeline.core.tempfiles import leftovers, replacing, write_atomic


def test_a_block_that_fails_leaves_the_old_file_and_no_temporary(tmp_path):
    path = write_atomic(tmp_path / "table.csv", "old\n")
    with pytest.raises(RuntimeError), replacing(path) as tmp:
        tmp.write_text("half of the new")
        raise RuntimeError("killed mid-write")
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]


def test_a_finished_block_replaces_the_file_and_its_temporary_is_named_for_its_writer(tmp_path):
    path = tmp_path / "grid.nc"
    with replacing(path) as tmp:
        tmp.write_bytes(b"new")
        assert tmp.parent == tmp_path and tmp.name.startswith(".grid.nc.") and tmp.name.endswith(".tmp")
        assert leftovers(tmp_path, own=True) == [tmp]  # removable as this process's leftover
    assert path.read_bytes() == b"new" and leftovers(tmp_path, own=True) == []
    write_atomic(path, b"newer")
    assert path.read_bytes() == b"newer"
