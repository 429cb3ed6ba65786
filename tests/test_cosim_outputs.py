"""Owned, atomic output folders (cosim/results/outputs.py): the manifest contract."""

import json
import resource

import pytest

from cosim.outputs import (
    OutputError,
    OutputExistsError,
    RunFolder,
    atomic_write_bytes,
    read_manifest,
    verify,
)


def test_run_folder_renames_into_place_with_manifest(tmp_path):
    target = tmp_path / "run"
    with RunFolder(target, command="test") as rf:
        assert not target.exists()
        (rf.tmp / "a.txt").write_text("hello")
        rf.finish("complete")
    man = read_manifest(target)
    assert man["status"] == "complete" and man["command"] == "test"
    assert [f["path"] for f in man["files"]] == ["a.txt"]
    assert man["files"][0]["size"] == 5
    assert verify(target)
    (target / "a.txt").write_text("hellO")
    assert not verify(target)
    assert not list(tmp_path.glob(".*"))


def test_non_empty_target_refused_and_overwrite_replaces_whole(tmp_path):
    target = tmp_path / "run"
    target.mkdir()
    (target / "old.csv").write_text("old")
    with pytest.raises(OutputExistsError, match="--overwrite"):
        RunFolder(target)
    with RunFolder(target, overwrite=True) as rf:
        (rf.tmp / "new.csv").write_text("new")
        rf.finish("complete")
    assert sorted(p.name for p in target.iterdir()) == ["manifest.json", "new.csv"]


@pytest.mark.parametrize("exc, status", [(KeyboardInterrupt, "interrupted"),
                                         (RuntimeError, "failed")])
def test_exception_marks_partial_folder(tmp_path, exc, status):
    target = tmp_path / "run"
    with pytest.raises(exc), RunFolder(target) as rf:
        (rf.tmp / "partial.csv").write_text("1,2\n")
        raise exc("stop")
    man = read_manifest(target)
    assert man["status"] == status
    assert [f["path"] for f in man["files"]] == ["partial.csv"]


def test_atomic_write_leaves_no_truncated_file_and_names_it(tmp_path):
    path = tmp_path / "big.bin"
    old = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1000, old[1]))
    try:
        import signal

        prev = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        with pytest.raises(OutputError, match="big.bin"):
            atomic_write_bytes(path, b"x" * 100_000)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old)
        signal.signal(signal.SIGXFSZ, prev)
    assert list(tmp_path.iterdir()) == []


def test_manifest_is_json_with_every_field(tmp_path):
    with RunFolder(tmp_path / "r") as rf:
        rf.finish("complete", runs=[{"name": "a", "status": "complete"}])
    man = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert set(man) >= {"status", "command", "version", "started", "finished", "files", "runs"}
