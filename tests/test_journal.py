"""Log records under systemd's journal: native-protocol datagrams with a priority and the arm as
fields (on a real `AF_UNIX` socket, decoded as systemd documents it), `<N>`-prefixed single
lines on stderr where that socket is missing, and the plain lines elsewhere."""

from __future__ import annotations

import io
import logging
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from sparkd.service.journal import PROJECT, JournalHandler, PrefixFormatter, configure_logging
from tests.support.journal import JournalSocket

log = logging.getLogger("sparkd.control.arm_control")


@pytest.fixture
def journal(tmp_path: Path) -> Iterator[JournalSocket]:
    socket = JournalSocket(tmp_path / "journal.socket")
    yield socket
    socket.close()


@pytest.fixture(autouse=True)
def _root_restored() -> Iterator[None]:
    """The tests reconfigure the root logger; each leaves it as it found it."""
    root = logging.getLogger()
    handlers = root.handlers[:]
    levels = {name: logging.getLogger(name).level for name in ("", *PROJECT)}
    yield
    for handler in root.handlers[:]:
        if handler not in handlers:
            root.removeHandler(handler)
            handler.close()
    root.handlers[:] = handlers
    for name, level in levels.items():
        logging.getLogger(name).setLevel(level)


def _journal_stream(path: Path, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    stream = path.open("w", encoding="utf-8")
    st = os.fstat(stream.fileno())
    monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
    return stream


def test_a_record_is_one_datagram_with_priority_arm_and_source(journal: JournalSocket) -> None:
    handler = JournalHandler(str(journal.path))
    log.addHandler(handler)
    try:
        log.warning("%s: stopped: leader stale for %.3f s", "left", 0.2, extra={"arm": "left"})
        fields = journal.receive()
        try:
            raise ValueError("two\nlines")
        except ValueError:
            log.error("the follower failed", exc_info=True)
        failed = journal.receive()
    finally:
        log.removeHandler(handler)
        handler.close()
    assert fields["MESSAGE"] == "left: stopped: leader stale for 0.200 s"
    assert fields["PRIORITY"] == "4" and fields["ARM"] == "left"
    assert fields["SYSLOG_IDENTIFIER"] == "sparkd" and fields["LOGGER"] == log.name
    assert fields["CODE_FILE"] == __file__ and fields["CODE_FUNC"].startswith("test_a_record")
    # One line per event; the traceback, lines and all, in a field of its own.
    assert failed["PRIORITY"] == "3" and "ARM" not in failed
    assert failed["MESSAGE"] == "the follower failed (ValueError: two ⏎ lines)"
    assert (
        failed["TRACEBACK"].startswith("Traceback")
        and "ValueError: two\nlines" in failed["TRACEBACK"]
    )


def test_under_the_journal_records_go_to_its_socket(
    journal: JournalSocket, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    stream = _journal_stream(tmp_path / "stderr", monkeypatch)
    assert configure_logging("info", stream, str(journal.path)) == "journal"
    log.info("%s: engaged", "right", extra={"arm": "right"})
    log.debug("below the level: not sent")
    log.warning("after it")
    engaged = journal.receive()
    assert engaged.pop("CODE_LINE").isdigit()
    assert engaged == {**journal_fields("right: engaged", "6"), "ARM": "right"}
    assert journal.receive()["MESSAGE"] == "after it"
    stream.close()
    assert (tmp_path / "stderr").read_text() == ""


def journal_fields(message: str, priority: str) -> dict[str, str]:
    """The fields of a record this module's `log` sent from this test file's line."""
    return {"MESSAGE": message, "PRIORITY": priority, "SYSLOG_IDENTIFIER": "sparkd",
            "LOGGER": log.name, "CODE_FILE": __file__,
            "CODE_FUNC": "test_under_the_journal_records_go_to_its_socket"}  # fmt: skip


def test_without_its_socket_each_record_is_one_prefixed_line_without_a_timestamp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    stream = _journal_stream(tmp_path / "stderr", monkeypatch)
    where = configure_logging("info", stream, str(tmp_path / "no-journal"))
    log.warning("%s: stopped: leader jumped", "left", extra={"arm": "left"})
    log.critical("the control loop has not ticked for 2.1 s:\nstalled")
    log.info("left: engaged")
    stream.close()
    assert where == "journal stream"
    assert (tmp_path / "stderr").read_text().splitlines() == [
        "<4>left: stopped: leader jumped",
        "<2>the control loop has not ticked for 2.1 s: ⏎ stalled",
        "<6>left: engaged",
    ]


def test_on_a_terminal_or_a_file_lines_stay_plain(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("JOURNAL_STREAM", "0:0")  # another stream's: not this one
    with (tmp_path / "stderr").open("w", encoding="utf-8") as stream:
        assert configure_logging("warning", stream) == "stream"
        log.info("not shown at warning")
        log.warning("left: stopped: arm state stale for 0.012 s")
    assert (
        tmp_path / "stderr"
    ).read_text() == "sparkd: left: stopped: arm state stale for 0.012 s\n"


def test_a_record_the_journal_refuses_goes_to_stderr_instead(tmp_path: Path) -> None:
    """journald gone (or its queue full): the record is not lost, and nothing waits for it."""
    out = io.StringIO()
    fallback = logging.StreamHandler(out)
    fallback.setFormatter(PrefixFormatter())
    handler = JournalHandler(str(tmp_path / "nobody-listens"), fallback)
    log.addHandler(handler)
    try:
        log.warning("right: stopped: no leader sample", extra={"arm": "right"})
    finally:
        log.removeHandler(handler)
        handler.close()
    assert out.getvalue() == "<4>right: stopped: no leader sample\n"
