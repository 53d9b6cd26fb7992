import pytest

from swiftdiff.files import written_whole


def test_the_file_appears_whole_when_the_block_ends(tmp_path):
    path = tmp_path / "deep" / "table.csv"
    with written_whole(path) as partial:
        assert partial.parent == path.parent and partial.suffix == ".csv" and partial != path
        partial.write_text("a,b\n")
        assert not path.exists()
    assert path.read_text() == "a,b\n" and [p.name for p in path.parent.iterdir()] == ["table.csv"]


def test_a_failed_write_keeps_the_old_file_and_leaves_nothing(tmp_path):
    path = tmp_path / "model.pt"
    path.write_text("old")
    with pytest.raises(RuntimeError), written_whole(path) as partial:
        partial.write_text("half")
        raise RuntimeError("disk full")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["model.pt"]
