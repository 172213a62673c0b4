"""The XLA settings mpajax asks for before JAX starts its CPU backend: a wider vector width on CPUs with
AVX-512 (at import), and one intra-op thread for the processes of a ``--jobs`` run (``one_thread_pool``).

XLA's CPU backend vectorises for 256-bit registers unless told otherwise. The fixed-step map kernel
(``_fixedstep``, ``_vecmath``) is float64 arithmetic over lanes, and on a CPU with AVX-512 it takes less CPU
time with 512-bit vectors, with the same results bit for bit (benchmarks/vector_width.py measures both). On a
CPU without AVX-512 the flag changes nothing, so it is not set there.

XLA reads ``XLA_FLAGS`` once, when JAX starts its first backend: the flag is added only before that, only if
the user's own ``XLA_FLAGS`` does not set the vector width, and never if ``MPAJAX_CPU_VECTOR_WIDTH=0``
(``MPAJAX_CPU_VECTOR_WIDTH=128``, ``256`` or ``512`` asks for that width whatever the CPU; ``auto``, or unset,
is the rule above).

The CPU backend runs the independent operations of a program on a pool of threads, one per core it may use
(``PJRT_NPROC`` sets the count). A process of a ``--jobs`` run is pinned to one core, where a second thread
only takes turns with the first and hands work across: one thread runs the fixed-step kernel in less time
(benchmarks/threads.py, docs/parallel.md). Plain Python: no JAX here.
"""

import os
import sys

VECTOR_WIDTH_ENV = "MPAJAX_CPU_VECTOR_WIDTH"
THREADS_ENV = "PJRT_NPROC"  # read by XLA's CPU client when it is made: the size of its thread pools
VECTOR_WIDTH_FLAG = "--xla_cpu_prefer_vector_width"
_WIDTHS = ("128", "256", "512")


def cpu_has_avx512(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether the CPU reports AVX-512F (Linux's /proc/cpuinfo; False where it cannot be read)."""
    try:
        with open(cpuinfo, encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return "avx512f" in line.split(":", 1)[-1].split()
    except OSError:
        pass
    return False


def _backend_started() -> bool:
    jax = sys.modules.get("jax")
    if jax is None:
        return False
    xb = sys.modules.get("jax._src.xla_bridge")
    started = getattr(xb, "backends_are_initialized", None)
    return True if started is None else bool(started())  # unknown JAX internals: assume too late


def requested_width(environ=None) -> str | None:
    """What ``MPAJAX_CPU_VECTOR_WIDTH`` asks for: None (0, off: XLA's default), "auto" (unset) or a width.

    Raises ValueError for any other value, naming what is allowed. Reads only the environment."""
    env = os.environ if environ is None else environ
    choice = env.get(VECTOR_WIDTH_ENV, "").strip().lower()
    if choice in ("0", "off", "no", "false"):
        return None
    if choice in ("", "auto"):
        return "auto"
    if choice not in _WIDTHS:
        raise ValueError(f"{VECTOR_WIDTH_ENV}={env[VECTOR_WIDTH_ENV]!r}: allowed are 0 (XLA's default), "
                         f"auto, {', '.join(_WIDTHS)}")
    return choice


def vector_width(environ=None, cpuinfo: str = "/proc/cpuinfo") -> str | None:
    """The vector width mpajax would ask XLA for, or None to leave XLA's default (``requested_width``, with
    "auto" resolved by the CPU: 512 with AVX-512, else None). Raises ValueError as ``requested_width``."""
    choice = requested_width(environ)
    if choice == "auto":
        return "512" if cpu_has_avx512(cpuinfo) else None
    return choice


def apply_cpu_flags(environ=None, cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Add the vector-width flag to ``XLA_FLAGS`` where it applies (see the module docstring); True if added.

    A bad ``MPAJAX_CPU_VECTOR_WIDTH`` is warned about and XLA's default kept: a speed setting should not
    make ``import mpajax`` fail (the ``mpajax`` command refuses it, exit code 2)."""
    env = os.environ if environ is None else environ
    try:
        width = vector_width(env, cpuinfo)
    except ValueError as e:
        import warnings

        warnings.warn(f"{e}; XLA's default vector width is used", RuntimeWarning, stacklevel=2)
        return False
    if width is None or _backend_started():
        return False
    have = env.get("XLA_FLAGS", "").split()
    if any(f.split("=", 1)[0] == VECTOR_WIDTH_FLAG for f in have):
        return False  # the user's choice wins
    env["XLA_FLAGS"] = " ".join([*have, f"{VECTOR_WIDTH_FLAG}={width}"])
    return True


def one_thread_pool(environ=None) -> bool:
    """Ask the CPU backend for one intra-op thread (``PJRT_NPROC=1``), for a process that runs on one core; True
    if set. Only before the backend starts and only if the user has not set ``PJRT_NPROC`` (their choice wins).
    The results do not change: the same operations run, one after another instead of on two threads."""
    env = os.environ if environ is None else environ
    if env.get(THREADS_ENV, "").strip() or _backend_started():
        return False
    env[THREADS_ENV] = "1"
    return True
