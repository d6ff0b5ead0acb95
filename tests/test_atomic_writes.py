"""A killed run never leaves a half-written result (rzeppa_jax/_io.py): a process SIGKILLed in
the middle of writing a large JSON leaves the earlier file whole; the same kill through a plain
write leaves a truncated one (the control: the test can tell the two apart)."""

import json
import os
import subprocess
import sys
import textwrap

import pytest
from _process import kill_when

# the child writes A (small, complete), then B (~75 MB of JSON, ~1 s to encode and write), in
# a loop, with the writer under test; the parent kills it while B is being written
CHILD = textwrap.dedent("""
    import json, sys
    from pathlib import Path
    from rzeppa_jax import _io
    path, atomic = Path(sys.argv[1]), sys.argv[2] == "atomic"
    write = _io.write_json if atomic else (lambda p, d: p.write_text(json.dumps(d)))
    write(path, {"run": "A", "values": [1.0, 2.0]})
    print("A", flush=True)
    big = {"run": "B", "values": [0.1 * i for i in range(4_000_000)]}
    while True:
        write(path, big)
""")


def _kill_while_writing(tmp_path, atomic: bool) -> str:
    """Start the child, wait until it writes B (the .part file or the target growing past A),
    SIGKILL it, and return what the target holds."""
    path = tmp_path / "summary.json"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path),
                             "atomic" if atomic else "plain"], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "A"
    except BaseException:
        proc.kill()
        raise
    a_size = path.stat().st_size
    writing = path.with_name(path.name + ".part") if atomic else path
    # B's bytes are arriving: kill now
    kill_when(proc, lambda: writing.exists()
              and writing.stat().st_size > (0 if atomic else a_size), timeout=60, poll=0.002)
    return path.read_text()


@pytest.mark.parametrize("attempt", range(2))
def test_a_killed_write_leaves_the_earlier_file_whole(tmp_path, attempt):
    """Killed while B was being written (its .part growing): the target is A, whole, or (if
    the kill came just after a rename) B, whole; never a prefix.  Two kills."""
    text = _kill_while_writing(tmp_path, atomic=True)
    data = json.loads(text)  # parses: complete
    assert data["run"] in ("A", "B")
    if data["run"] == "B":
        assert len(data["values"]) == 4_000_000


def test_a_killed_plain_write_leaves_a_truncated_file(tmp_path):
    """The control: the same kill through a plain write (open, write) leaves a file that is
    neither A nor B: the test above would catch a writer that is not atomic."""
    text = _kill_while_writing(tmp_path, atomic=False)
    with pytest.raises(json.JSONDecodeError):
        json.loads(text)
    assert len(text) > 0 and os.path.getsize(tmp_path / "summary.json") == len(text)
