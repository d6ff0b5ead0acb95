"""Several cooperating processes for Monte Carlo and allocation, through ``jax.distributed``.

Every process runs the same command; after ``initialize`` JAX's ``jax.devices()`` spans the
devices of all of them.  Each process evaluates its own contiguous block of every chunk on
its own devices, with a program of its own (``local_share``), the per-sample results are
gathered to every process (``process_allgather``), and process 0 alone writes files.  On the
CPU the cross-process collectives are Gloo's (TCP), which JAX ships.

Where the processes learn who they are, first found wins:

1. flags: ``--coordinator HOST:PORT --num-processes N --process-id I``;
2. the environment: ``RZEPPA_COORDINATOR``, ``RZEPPA_NUM_PROCESSES``, ``RZEPPA_PROCESS_ID``;
3. a Slurm job step of more than one task (``srun``, which sets ``SLURM_STEP_NUM_TASKS`` > 1;
   a plain command in a batch script is one process): JAX's own cluster detection reads
   Slurm's variables (coordinator on the first node);
4. otherwise one process: nothing is initialised.

Failures are bounded in time and named: processes that have not all joined within the join
time-out (``RZEPPA_JOIN_TIMEOUT``, default 120 s) each print one line naming the coordinator
and exit 1 (``initialize``); a process that dies mid-run makes the next collective of the
others fail at once (Gloo: "connection closed by peer"), which the commands report with what
to do (``--resume`` on every process) and exit 1 (``abandon``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import sys

ENV = {"coordinator": "RZEPPA_COORDINATOR", "num_processes": "RZEPPA_NUM_PROCESSES",
       "process_id": "RZEPPA_PROCESS_ID"}
# seconds a process waits for all the others to join (JAX's default is 300)
DEFAULT_TIMEOUT_S = 120
# seconds without a heartbeat before the coordination service declares a process dead
# (JAX's default is 100); a dead peer is normally seen sooner, at the next collective
HEARTBEAT_S = 30


class DistributedError(RuntimeError):
    """Processes that cannot start or finish together (the message says which and why)."""


@dataclasses.dataclass(frozen=True)
class Cluster:
    """Who this process is among ``num_processes`` cooperating ones, and where that came from
    ("flags", "environment", "slurm" or "single")."""

    num_processes: int = 1
    process_id: int = 0
    coordinator: str | None = None
    source: str = "single"

    @property
    def multi(self) -> bool:
        return self.num_processes > 1 or self.source == "slurm"

    def describe(self) -> str:
        if not self.multi:
            return "1 process"
        if self.source == "slurm":
            return "Slurm tasks (JAX's cluster detection)"
        return f"process {self.process_id} of {self.num_processes} (coordinator {self.coordinator})"


def _int(value, where):
    try:
        return int(str(value).strip())
    except ValueError:
        raise DistributedError(f"{where} = {value!r}; allowed: an integer") from None


def resolve(coordinator=None, num_processes=None, process_id=None, environ=None) -> Cluster:
    """The ``Cluster`` from flags, else the environment, else Slurm, else one process; a
    ``DistributedError`` (what, which value, what is allowed) for an incomplete or
    inconsistent set."""
    environ = os.environ if environ is None else environ
    flags = {"coordinator": coordinator, "num_processes": num_processes, "process_id": process_id}
    names = {"coordinator": "--coordinator", "num_processes": "--num-processes",
             "process_id": "--process-id"}
    source = None
    if any(v is not None for v in flags.values()):
        given, source = flags, "flags"
    elif any(environ.get(v) for v in ENV.values()):
        given, source = {k: environ.get(v) for k, v in ENV.items()}, "environment"
        names = ENV
    elif _int(environ.get("SLURM_STEP_NUM_TASKS") or "1", "SLURM_STEP_NUM_TASKS") > 1:
        return Cluster(source="slurm")
    else:
        return Cluster()
    missing = [names[k] for k, v in given.items() if v is None or v == ""]
    if missing:
        raise DistributedError(
            f"{', '.join(missing)} not given; allowed: all three of {names['coordinator']}, "
            f"{names['num_processes']} and {names['process_id']} (from the {source}), or none")
    n = _int(given["num_processes"], names["num_processes"])
    i = _int(given["process_id"], names["process_id"])
    if n < 1:
        raise DistributedError(f"{names['num_processes']} = {n}; allowed: an integer >= 1")
    if not 0 <= i < n:
        raise DistributedError(f"{names['process_id']} = {i}; allowed: 0 to {n - 1} "
                               f"({names['num_processes']} = {n})")
    addr = str(given["coordinator"]).strip()
    m = re.fullmatch(r"(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.\-]+):(\d{1,5})", addr)
    if not m or not 0 < int(m.group(2)) < 65536:
        raise DistributedError(f"{names['coordinator']} = {addr!r}; allowed: HOST:PORT with a "
                               "port in 1..65535 (process 0's host, a free port)")
    return Cluster(num_processes=n, process_id=i, coordinator=addr, source=source)


def join_timeout(environ=None) -> float:
    """Seconds to wait for every process to join: ``$RZEPPA_JOIN_TIMEOUT`` or
    ``DEFAULT_TIMEOUT_S`` (raise it where a scheduler starts the processes far apart)."""
    environ = os.environ if environ is None else environ
    raw = environ.get("RZEPPA_JOIN_TIMEOUT")
    if raw is None or raw == "":
        return float(DEFAULT_TIMEOUT_S)
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise DistributedError(f"RZEPPA_JOIN_TIMEOUT = {raw!r}; allowed: seconds > 0")
    return value


def initialize(cluster: Cluster, timeout_s: float | None = None) -> None:
    """Join the other processes (before any JAX computation); nothing for one process.

    When they have not all joined within ``timeout_s`` (default ``join_timeout()``), this
    process prints why (naming the coordinator and what to check) and exits with status 1:
    XLA's own time-out would abort it with a C++ stack trace instead, from a thread no
    Python exception reaches, so a watchdog (a Python timer, which runs while the join
    blocks) ends it first.  Errors XLA raises in Python are a ``DistributedError``."""
    if not cluster.multi:  # one process (multi: N > 1, or a Slurm step)
        return
    import threading

    import jax

    timeout_s = join_timeout() if timeout_s is None else float(timeout_s)
    # cross-process collectives of CPU devices (the default, "none", has none)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    kw = {}
    if cluster.source != "slurm":
        kw = dict(coordinator_address=cluster.coordinator, num_processes=cluster.num_processes,
                  process_id=cluster.process_id)
    advice = ("start every process with the same command and coordinator, --process-id 0 "
              "to N-1 (0 on the coordinator's host), and check that the address is reachable")
    watchdog = threading.Timer(timeout_s, lambda: abandon(
        f"{cluster.describe()}: the processes did not all join within {timeout_s:g} s; "
        f"{advice} (RZEPPA_JOIN_TIMEOUT sets the wait)"))
    watchdog.daemon = True
    watchdog.start()
    try:
        # XLA's time-out after ours: ours says what happened
        jax.distributed.initialize(**kw, initialization_timeout=int(timeout_s) + 30,
                                   heartbeat_timeout_seconds=HEARTBEAT_S)
    except Exception as e:  # noqa: BLE001 - XLA raises several types; all mean "not joined"
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise DistributedError(f"{cluster.describe()}: could not join ({first[:200]}); "
                               f"{advice}") from None
    finally:
        watchdog.cancel()


def process_index() -> int:
    import jax

    return jax.process_index()


def is_writer() -> bool:
    """True on the process that writes files (process 0; the only one without a cluster)."""
    return process_index() == 0


def peer_lost(error: BaseException) -> bool:
    """Whether ``error`` is a collective that failed because another process went away."""
    import jax

    if jax.process_count() < 2:
        return False
    text = str(error)
    return any(s in text for s in ("Gloo", "Connection closed by peer", "connection reset",
                                   "Socket closed", "UNAVAILABLE", "DEADLINE_EXCEEDED",
                                   "CoordinationService"))


def abandon(message: str) -> None:
    """Report a run the processes cannot finish together and end this process with exit 1.

    ``os._exit``: JAX's exit handler would otherwise shut the distributed client down, which
    aborts the process with a C++ stack trace when a peer is gone."""
    print(f"rzeppa: {message}", file=sys.stderr)
    sys.stderr.flush()
    sys.stdout.flush()
    os._exit(1)


def broadcast(x):
    """Process 0's value of a small host array on every process (the identity for one)."""
    import jax
    import numpy as np

    if jax.process_count() < 2:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.broadcast_one_to_all(np.asarray(x)))


def side_by_side(fn, items, threads: int) -> list:
    """[fn(item) for item in items], ``threads`` at a time from a thread pool where more
    than one (``chunk_threads``), in order."""
    if threads <= 1 or len(items) <= 1:
        return [fn(item) for item in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(threads) as pool:
        return list(pool.map(fn, items))


def local_share(devices) -> tuple[list, int, int]:
    """(this process's devices among ``devices``, its rank among their processes, how many
    processes): each process solves a contiguous block of each chunk (``block``) on its own
    devices, in a program without collectives, and the blocks are gathered after it.  One
    program over the global mesh instead kept the joints of every process in one vmapped
    while loop, whose predicate was then all-reduced over Gloo at every iteration: measured,
    a chunk of 16 every 1.0 s on two processes against 0.09-0.18 s on one."""
    import jax

    me = jax.process_index()
    procs = sorted({d.process_index for d in devices})
    return [d for d in devices if d.process_index == me], procs.index(me), len(procs)


def process_chunk(chunk_size: int, devices) -> int:
    """The chunk of a run over ``devices``: ``chunk_size`` joints for each process (rounded
    up to a multiple of its own devices), so that every process solves its block with the
    program of a one-process run, compiled once for all of them (``_cache``), not its own."""
    local, _, n_proc = local_share(devices)
    return int(math.ceil(chunk_size / len(local)) * len(local)) * n_proc


def block(x, rank: int, n: int):
    """The rank-th of n equal contiguous blocks of x along its first axis."""
    m = x.shape[0] // n
    return x[rank * m:(rank + 1) * m]


def chunk_threads(params, settings, devices=None) -> int:
    """How many chunks run at once, each from its own thread: one a core where the chunk's
    program calls no LAPACK kernel (the batched quasi-static engine: its solves are written
    out, ``qs_batched.pivoted_solve``, and so are those of the allocation's gradient at its
    roots, "tangent", which ``allocate.SampleEvaluator`` checks) on one device in one
    process, else 1.
    jaxlib 0.10.2's batched LAPACK kernels wait on the thread pool they run on, and two at
    once deadlock it (experiments/lapack_deadlock.py); XLA runs one chunk's program on about
    one core, so the second core otherwise idles.  Measured on this 2-core machine, the
    paper's tolerances, 15 deg, chunks of 16: 7,578 against 5,225 samples a minute in the
    same process (1.54x, the same answers; docs/performance.md)."""
    import jax

    from .quasistatic import QuasiStaticSettings

    n_devices = len(jax.devices() if devices is None else devices)
    if (not isinstance(settings, QuasiStaticSettings) or n_devices > 1
            or jax.process_count() > 1
            or not settings.batched_engine(params)):  # reads .contact.hints only
        return 1
    return max(1, len(os.sched_getaffinity(0)))
