"""`surveyor devices test`: every failure is one ``surveyor: error:`` line, no traceback, no Errno tuple."""

from __future__ import annotations

import pytest

from surveyor.cli import main
from surveyor.devices.base import plain_reason


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("surveyor: error: "), err
    return lines[0]


def test_a_missing_serial_port_is_one_sentence_without_errno(tmp_path, capsys, no_leaked_threads):
    port = tmp_path / "ttyGONE"
    assert main(["devices", "test", f"serial:{port}", "--kind", "rangefinder", "--timeout", "0.5"]) == 1
    line = _one_error_line(capsys)
    assert "[Errno" not in line and "No such file or directory" in line and str(port) in line


@pytest.mark.parametrize("url", ["phyphox:http://[::1", "phyphox:http://phone:eighty", "sensorstream:udp://[::1"])
def test_a_malformed_url_is_one_line_exit_2(url, capsys, no_leaked_threads):
    assert main(["devices", "test", url, "--kind", "phone", "--timeout", "0.5"]) == 2
    assert "not a valid URL" in _one_error_line(capsys)


def test_control_characters_in_a_port_name_are_shown_not_sent(capsys, no_leaked_threads):
    assert main(["devices", "test", "serial:\x1b[2J", "--kind", "rangefinder", "--timeout", "0.5"]) == 1
    captured = capsys.readouterr()
    assert "\x1b" not in captured.out + captured.err
    assert "\\x1b[2J" in captured.err
    assert main(["devices", "test", "nope:\x1b]0;owned\x07", "--kind", "rangefinder"]) == 2
    assert "\x1b" not in capsys.readouterr().err


@pytest.mark.parametrize("value", ["inf", "nan", "-1", "0", "1e9"])
@pytest.mark.parametrize("option", ["--seconds", "--timeout"])
def test_impossible_durations_are_refused(option, value, capsys, no_leaked_threads):
    assert main(["devices", "test", "virtual:", "--kind", "rangefinder", option, value]) == 2
    assert option in _one_error_line(capsys)


def test_plain_reason_drops_errno_tuples():
    assert plain_reason(ConnectionRefusedError(111, "Connection refused")) == "Connection refused"
    assert plain_reason(FileNotFoundError(2, "No such file or directory", "/dev/x")) == (
        "No such file or directory: /dev/x"
    )
    assert plain_reason(ValueError("[Errno 5] could not read: [Errno 5] I/O")) == "could not read: I/O"
