"""The guarded config reader: every way a file can be bad is a ConfigError naming it."""

import errno
import os
import threading

import pytest

from scc_opt import ConfigError
from scc_opt.core.tomlio import MAX_CONFIG_BYTES, read_toml


def test_reads_a_regular_file(tmp_path):
    p = tmp_path / "ok.toml"
    p.write_text('a = 1\nb = "x"\n[t]\nc = [1.5, 2]\n')
    assert read_toml(p) == {"a": 1, "b": "x", "t": {"c": [1.5, 2]}}
    assert read_toml(str(p)) == read_toml(p)


@pytest.mark.parametrize(
    "make, pattern",
    [
        (lambda d: d / "missing.toml", "file not found"),
        (lambda d: d, "got a folder"),
        (lambda d: "/dev/zero", "got a character device"),
        (lambda d: "/dev/null", "got a character device"),
    ],
)
def test_refuses_what_is_not_a_regular_file(tmp_path, make, pattern):
    target = make(tmp_path)
    with pytest.raises(ConfigError, match=pattern) as exc:
        read_toml(target)
    assert str(target) in str(exc.value)


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    box = {}

    def read():
        try:
            read_toml(fifo)
        except ConfigError as exc:
            box["err"] = str(exc)

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(10)
    if t.is_alive():  # unblock the reader before failing
        with open(fifo, "w"):
            pass
        pytest.fail("read_toml blocked on a FIFO")
    assert "FIFO" in box["err"] and str(fifo) in box["err"]


def test_size_cap(tmp_path):
    p = tmp_path / "big.toml"
    p.write_bytes(b"# " + b"x" * MAX_CONFIG_BYTES + b"\n")
    with pytest.raises(ConfigError, match="too large.*1 MiB"):
        read_toml(p)
    p.write_bytes(b"a = 1\n" + b"#" * (MAX_CONFIG_BYTES - 7) + b"\n")  # exactly at the cap
    assert os.path.getsize(p) == MAX_CONFIG_BYTES and read_toml(p) == {"a": 1}


@pytest.mark.parametrize(
    "data, line, col",
    [
        (b"\xff = 1\n", 1, 1),
        (b'a = 1\nb = "caf\xe9"\n', 2, 9),
        (b'a = 1\n\nname = "\xc3\xa9t\xc3"\n', 3, 11),  # truncated 2-byte sequence
    ],
)
def test_invalid_utf8_reports_line_and_column(tmp_path, data, line, col):
    p = tmp_path / "latin1.toml"
    p.write_bytes(data)
    with pytest.raises(ConfigError, match=f"not valid UTF-8 at line {line}, column {col}"):
        read_toml(p)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files of mode 000")
def test_unreadable_file(tmp_path):
    p = tmp_path / "secret.toml"
    p.write_text("a = 1\n")
    p.chmod(0)
    with pytest.raises(ConfigError, match="permission denied"):
        read_toml(p)


def test_permission_error_is_reported(tmp_path, monkeypatch):
    p = tmp_path / "secret.toml"
    p.write_text("a = 1\n")
    real_open = os.open

    def deny(path, *a, **k):
        if os.fspath(path) == str(p):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(os, "open", deny)
    with pytest.raises(ConfigError, match="permission denied") as exc:
        read_toml(p)
    assert str(p) in str(exc.value)


@pytest.mark.parametrize(
    "path, pattern",
    [
        ("a\0b.toml", "NUL byte"),
        ("x" * 300 + ".toml", "file name too long"),
        ("/".join(["d" * 200] * 25) + ".toml", "path too long"),
        ("", "empty"),
    ],
)
def test_bad_path_text(path, pattern):
    with pytest.raises(ConfigError, match=pattern) as exc:
        read_toml(path)
    assert "\0" not in str(exc.value) and len(str(exc.value)) < 300


def test_name_too_long_from_the_os(tmp_path, monkeypatch):
    import scc_opt.core.tomlio as tomlio

    def too_long(path, *a, **k):
        raise OSError(errno.ENAMETOOLONG, "File name too long", str(path))

    monkeypatch.setattr(tomlio.os, "open", too_long)
    with pytest.raises(ConfigError, match="file name too long"):
        read_toml(tmp_path / "a.toml")


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("a = = 1\n", "malformed TOML"),
        ("a = [" * 5000 + "\n", "malformed TOML"),
        ("d = 1979-02-30\n", "malformed TOML"),
    ],
)
def test_malformed(tmp_path, text, pattern):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=pattern):
        read_toml(p)


def test_not_a_path():
    with pytest.raises(ConfigError, match="expected a path"):
        read_toml(["a.toml"])
