"""Tests of planegeom.files: atomic writes and early output-path checks."""

import os

import pytest

from planegeom.files import atomic_write, check_output_path, write_text


def test_a_completed_write_replaces_the_file(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with atomic_write(target, "w") as f:
        f.write("new")
        assert target.read_text() == "old"   # nothing visible before the end
    assert target.read_text() == "new"
    assert sorted(os.listdir(tmp_path)) == ["a.txt"]


def test_an_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "a.bin"
    target.write_bytes(b"old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(target) as f:
            f.write(b"partial")
            raise KeyboardInterrupt
    assert target.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["a.bin"]
    with pytest.raises(RuntimeError):
        with atomic_write(tmp_path / "never.bin") as f:
            raise RuntimeError("boom")
    assert sorted(os.listdir(tmp_path)) == ["a.bin"]


def test_write_text(tmp_path):
    assert write_text(tmp_path / "x.md", "hello\n").read_text() == "hello\n"


@pytest.mark.parametrize("make, match", [
    (lambda d: d / "missing" / "x.json", "the folder .* does not exist"),
    (lambda d: d, "is a folder"),
    (lambda d: d / "x.txt", "ending in .json"),
    (lambda d: "", "expected a file path"),
])
def test_bad_output_paths_are_named(tmp_path, make, match):
    with pytest.raises(ValueError, match=f"json: .*{match}"):
        check_output_path(make(tmp_path), "json", suffix=".json")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_an_unwritable_folder_is_found_before_work(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    with pytest.raises(ValueError, match="is not writable"):
        check_output_path(locked / "x.json", "json")


def test_bad_mode():
    with pytest.raises(ValueError, match="mode: expected 'w' or 'wb'"):
        with atomic_write("x", "a"):
            pass


def test_a_path_writer_s_files_arrive_together_or_not_at_all(tmp_path):
    from planegeom.files import atomic_write_path

    def two_files(tmp):
        tmp.write_text("mesh")
        tmp.with_suffix(".mtl").write_text("material")

    atomic_write_path(tmp_path / "scene.obj", two_files)
    assert sorted(os.listdir(tmp_path)) == ["scene.mtl", "scene.obj"]

    def fails(tmp):
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        atomic_write_path(tmp_path / "other.obj", fails)
    assert sorted(os.listdir(tmp_path)) == ["scene.mtl", "scene.obj"]


def test_written_files_get_the_usual_mode_not_mkstemp_s_private_one(tmp_path):
    mask = os.umask(0o022)
    try:
        new = write_text(tmp_path / "new.txt", "x")
        assert new.stat().st_mode & 0o777 == 0o644
        old = tmp_path / "old.txt"
        old.write_text("y")
        old.chmod(0o640)
        write_text(old, "z")
        assert old.stat().st_mode & 0o777 == 0o640       # replacing a file keeps its mode
    finally:
        os.umask(mask)


def test_a_folder_where_no_file_can_be_created_is_found_before_work():
    # sysfs refuses new files even to root, whom os.access lets through
    with pytest.raises(ValueError, match=r"^json: (cannot write in the folder '/sys'|the folder '/sys' is not writable)"):
        check_output_path("/sys/x.json", "json")


def test_an_os_error_while_writing_is_a_value_error_naming_the_argument(tmp_path):
    import errno

    target = tmp_path / "a.bin"
    target.write_bytes(b"old")
    with pytest.raises(ValueError, match=r"^out: writing '.*a\.bin' failed \(No space left on device\)"):
        with atomic_write(target) as f:
            f.write(b"partial")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert target.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["a.bin"]
