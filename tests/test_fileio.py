"""surveyor.fileio: atomic writes leave the old file or the new one, and no temporary files."""

from __future__ import annotations

import os
import stat

import pytest
from hypothesis import given
from hypothesis import strategies as st

from surveyor.errors import UserInputError
from surveyor.fileio import replacing, safe_path_component, write_bytes_atomic, write_text_atomic


def test_writes_replace_the_file_and_leave_nothing_else(tmp_path):
    target = tmp_path / "plan.csv"
    target.write_text("old")
    write_text_atomic(target, "a,b\r\n", newline="")
    assert target.read_bytes() == b"a,b\r\n"
    write_bytes_atomic(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.csv"]


def test_a_failing_writer_keeps_the_old_file(tmp_path):
    target = tmp_path / "camera.yaml"
    target.write_text("old")
    with pytest.raises(RuntimeError), replacing(target, suffix=".yaml") as tmp:
        assert tmp.suffix == ".yaml" and tmp.parent == tmp_path
        tmp.write_text("half")
        raise RuntimeError("writer died")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["camera.yaml"]


def test_missing_folder_is_an_oserror(tmp_path):
    with pytest.raises(FileNotFoundError):
        write_text_atomic(tmp_path / "nowhere" / "x.json", "{}")


@pytest.mark.skipif(os.name != "posix", reason="POSIX permission bits")
def test_new_files_get_the_umask_permissions_not_private_ones(tmp_path):
    old = os.umask(0o022)
    try:
        path = write_text_atomic(tmp_path / "calibration.json", "{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_read_image_colour_grey_and_clear_errors(tmp_path):
    import cv2
    import numpy as np
    import pytest

    from surveyor.errors import UserInputError
    from surveyor.fileio import read_image

    path = tmp_path / "x.png"
    cv2.imwrite(str(path), np.full((6, 8, 3), 200, np.uint8))
    assert read_image(path).shape == (6, 8, 3)
    assert read_image(path, gray=True).shape == (6, 8)
    with pytest.raises(UserInputError, match=r"^missing\.png: no such image file$"):
        read_image(tmp_path / "missing.png", "missing.png")
    (tmp_path / "bad.jpg").write_bytes(b"not an image")
    with pytest.raises(UserInputError, match=r"bad\.jpg: not a readable image"):
        read_image(tmp_path / "bad.jpg", "bad.jpg")
    (tmp_path / "empty.jpg").write_bytes(b"")
    with pytest.raises(UserInputError, match="does not decode"):
        read_image(tmp_path / "empty.jpg")


# -- names that become paths (issue 13 item 1) ------------------------------------------------------


@pytest.mark.parametrize("name", ["../other/g_h1.jpg", "..", ".", "/etc/passwd", "a/b.jpg", "a\\b.jpg",
                                  "C:evil.jpg", "x\x00.jpg", "x\x1b[2J.jpg", "x\n.jpg", "", "  ",
                                  "a\u202egpj.exe", "\udcff.jpg", "x" * 256])
def test_unsafe_names_are_refused_naming_the_name(name):
    with pytest.raises(UserInputError) as caught:
        safe_path_component(name)
    message = str(caught.value)
    assert repr(name)[:40] in message and "\n" not in message and "\x1b" not in message


@pytest.mark.parametrize("name", ["P01_h1.jpg", "g ü 2.png", "a..b.jpg", ".hidden.jpg", "x" * 255])
def test_plain_names_pass_unchanged(name):
    assert safe_path_component(name) == name


@given(st.text(max_size=40))
def test_an_accepted_name_stays_one_component_inside_the_folder(tmp_path_factory, name):
    folder = tmp_path_factory.getbasetemp() / "out"
    try:
        safe_path_component(name)
    except UserInputError:
        return
    target = (folder / name).resolve()
    assert target.parent == folder.resolve() and target.name == name
