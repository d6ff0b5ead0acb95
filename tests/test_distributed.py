"""Issue 22: how a process learns its place among several (flags, environment, Slurm), and
the messages for an incomplete or wrong set; the two-process runs themselves are in
tests/test_montecarlo.py and tests/test_allocate.py (they share those modules' programs)."""

import subprocess
import sys
import time

import pytest

from rzeppa_jax import cli
from rzeppa_jax import distributed as dist


def test_flags_then_environment_then_slurm_then_one_process():
    env = {"RZEPPA_COORDINATOR": "node0:1234", "RZEPPA_NUM_PROCESSES": "4",
           "RZEPPA_PROCESS_ID": "3", "SLURM_STEP_NUM_TASKS": "8"}
    c = dist.resolve("localhost:5000", 2, 1, environ=env)  # flags win
    assert (c.coordinator, c.num_processes, c.process_id, c.source) == (
        "localhost:5000", 2, 1, "flags")
    c = dist.resolve(environ=env)
    assert (c.coordinator, c.num_processes, c.process_id, c.source) == (
        "node0:1234", 4, 3, "environment")
    c = dist.resolve(environ={"SLURM_STEP_NUM_TASKS": "8", "SLURM_NTASKS": "8"})
    assert c.source == "slurm" and c.multi  # JAX's own detection reads Slurm's variables
    # one task, or a plain command in a batch script of several (no srun step): one process
    for environ in ({}, {"SLURM_STEP_NUM_TASKS": "1"}, {"SLURM_NTASKS": "8"}):
        c = dist.resolve(environ=environ)
        assert c.source == "single" and not c.multi
    dist.initialize(dist.resolve(environ={}))  # a no-op for one process


@pytest.mark.parametrize("args, environ, message", [
    (("localhost:5000", 2, None), {}, r"--process-id not given; allowed: all three"),
    ((None, None, None), {"RZEPPA_NUM_PROCESSES": "2"},
     r"RZEPPA_COORDINATOR, RZEPPA_PROCESS_ID not given"),
    (("localhost:5000", 2, 2), {}, r"--process-id = 2; allowed: 0 to 1"),
    (("localhost:5000", 0, 0), {}, r"--num-processes = 0; allowed: an integer >= 1"),
    (("localhost", 2, 0), {}, r"--coordinator = 'localhost'; allowed: HOST:PORT"),
    (("localhost:70000", 2, 0), {}, r"--coordinator = 'localhost:70000'; allowed: HOST:PORT"),
    ((None, None, None), {"RZEPPA_COORDINATOR": "h:1", "RZEPPA_NUM_PROCESSES": "two",
                          "RZEPPA_PROCESS_ID": "0"},
     r"RZEPPA_NUM_PROCESSES = 'two'; allowed: an integer"),
])
def test_incomplete_or_wrong_sets_name_the_value_and_what_is_allowed(args, environ, message):
    with pytest.raises(dist.DistributedError, match=message):
        dist.resolve(*args, environ=environ)


def test_cli_refuses_a_wrong_set_with_exit_2_and_one_line(capsys):
    assert cli.main(["montecarlo", "--n", "4", "--coordinator", "localhost:5000",
                     "--num-processes", "2", "--process-id", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--process-id = 5; allowed: 0 to 1" in err[0], err


def test_a_missing_process_is_a_time_out_that_names_the_coordinator():
    """Process 1 of 2 alone (process 0 never starts): `rzeppa montecarlo` gives up after the
    join time-out with one line naming the coordinator and what to check, exit 1, no C++
    abort, not a hang.  The time-out is shortened for the test (RZEPPA_JOIN_TIMEOUT; the
    default is distributed.DEFAULT_TIMEOUT_S = 120 s); the bound allows it plus the
    interpreter's and JAX's start-up (~5 s here) four times over."""
    import os

    env = dict(os.environ, RZEPPA_JOIN_TIMEOUT="3")
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "rzeppa_jax", "montecarlo", "--n", "4", "--quiet",
         "--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "1"],
        capture_output=True, text=True, timeout=120, env=env)
    waited = time.monotonic() - t0
    assert proc.returncode == 1, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr[-2000:]
    assert "process 1 of 2 (coordinator localhost:1)" in lines[0], lines[0]
    assert "did not all join within 3 s" in lines[0] and "reachable" in lines[0]
    assert waited < 3 + 4 * 5.0, waited


@pytest.mark.parametrize("raw", ["0", "-5", "soon"])
def test_a_bad_join_timeout_is_refused(raw):
    with pytest.raises(dist.DistributedError, match=f"RZEPPA_JOIN_TIMEOUT = '{raw}'; allowed"):
        dist.join_timeout({"RZEPPA_JOIN_TIMEOUT": raw})
    assert dist.join_timeout({}) == dist.DEFAULT_TIMEOUT_S
