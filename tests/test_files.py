"""jaxpole.files: atomic writes, strict JSON, outputs that are inputs."""

import json
import math
import os
import resource
import subprocess
import sys

import numpy as np
import pytest

from jaxpole import files


def _leftovers(folder):
    return [n for n in os.listdir(folder) if n.startswith(files.TMP_PREFIX)]


def test_atomic_write_replaces_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "a.txt"
    files.atomic_write_text(p, "old")
    files.atomic_write_text(p, "new")
    assert p.read_text() == "new"
    assert _leftovers(tmp_path) == []


def test_failed_write_keeps_the_old_file(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), files.atomic_open(p) as fh:
        fh.write("half of the new")
        raise RuntimeError("the data could not be produced")
    assert p.read_text() == "old"
    assert _leftovers(tmp_path) == []


def test_full_disk_keeps_the_old_file(tmp_path):
    # a child process limited to 1 KB files (ulimit -f 1) writes 1 MB: it fails
    # with EFBIG; the target keeps its content and no temporary is left
    p = tmp_path / "est.json"
    p.write_text('{"old": 1}')
    code = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, "
            "signal.SIG_IGN); resource.setrlimit(resource.RLIMIT_FSIZE, (1024, 1024));"
            "from jaxpole import files; files.write_json(sys.argv[1], "
            "{'x': 'y' * 1_000_000})")
    r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True,
                       text=True)
    assert r.returncode != 0 and "File too large" in r.stderr
    assert json.loads(p.read_text()) == {"old": 1}
    assert _leftovers(tmp_path) == []
    assert resource.getrlimit(resource.RLIMIT_FSIZE)  # this process is unlimited


def test_new_file_gets_the_usual_permissions(tmp_path):
    p = tmp_path / "sub" / "b.bin"
    files.atomic_write_bytes(p, b"\x00\x01")
    assert p.read_bytes() == b"\x00\x01"
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(p).st_mode & 0o777 == 0o666 & ~umask


def test_json_is_strict():
    value = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": np.float32(2.5),
             "d": np.arange(3), "e": (1, 2), "f": np.int64(7), 3: True}
    text = files.dumps(value)
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, None, 1.5], "c": 2.5,
                                "d": [0, 1, 2], "e": [1, 2], "f": 7, "3": True}
    with pytest.raises(TypeError, match="object"):
        files.json_safe(object())


def test_output_may_not_be_an_input(tmp_path):
    log = tmp_path / "log.csv"
    log.write_text("t,x\n")
    link = tmp_path / "link.csv"
    link.symlink_to(log)
    hard = tmp_path / "hard.csv"
    os.link(log, hard)
    for out in (log, link, hard, tmp_path / "." / "log.csv"):
        with pytest.raises(ValueError, match="is one of the inputs"):
            files.check_not_input(out, [log], "--json")
    files.check_not_input(tmp_path / "est.json", [log], "--json")
