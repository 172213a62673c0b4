"""The XLA flags the test suite compiles with."""

import os

# Compilation is most of the suite's CPU (test_stability + test_periodic: 64 of 95 s in XLA's backend compile),
# and the suite is CPU-bound on two cores. These flags make XLA's CPU backend compile with its older elemental
# emitters and without LLVM's optimisation passes: the same IEEE float64 arithmetic (no fast math, so no FMA
# contraction, docs/model.md), a slower program, about half the compile time (measured: 521 against 853 CPU-s
# for the whole suite). Results move only in the last bits; tests/test_codegen.py runs the library's key
# computations under XLA's default code generator, as users get it, and bounds the difference. The flags go to
# every subprocess through the environment. MPAJAX_TEST_DEFAULT_CODEGEN=1 runs the whole suite with the default
# code generator instead; a flag the user's own XLA_FLAGS already sets is left as the user set it.
TEST_XLA_FLAGS = ("--xla_cpu_use_fusion_emitters=false", "--xla_backend_optimization_level=0")


def use_test_codegen():
    """Add TEST_XLA_FLAGS to XLA_FLAGS (unless MPAJAX_TEST_DEFAULT_CODEGEN=1); idempotent."""
    if os.environ.get("MPAJAX_TEST_DEFAULT_CODEGEN", "0") not in ("", "0"):
        return
    have = os.environ.get("XLA_FLAGS", "").split()
    names = {f.split("=", 1)[0] for f in have}
    add = [f for f in TEST_XLA_FLAGS if f.split("=", 1)[0] not in names]
    if add:
        os.environ["XLA_FLAGS"] = " ".join([*have, *add])
