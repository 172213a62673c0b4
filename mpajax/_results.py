"""Why a solve stopped, as enumerations in the style of diffrax's ``RESULTS``, and the integers files store.

Inside jit a failure is data, never an exception: a solve returns an ``eqx.Enumeration`` item
(``Divergence`` for the model's domain, diffrax's ``RESULTS`` for the solver), compared with ``==``,
combined with ``Enumeration.where`` and named in messages through ``Divergence[item]`` (its text).

Arrays written to files (sweeps, Lyapunov and stability maps) hold integer codes, one per cell. The code of
an item is its index in a tuple of names written here, so a file stays readable without this package:

- ``divergence``: index into ``DIVERGENCE_CAUSES`` (0 "none", 1 "over_the_top", 2 "overstretched",
  3 "non_finite", 4 "solver_failure"); sweep files also store the tuple as ``cause_names``.
- ``result``: index into ``SOLVER_RESULTS``, the names of diffrax's ``RESULTS`` (0 "successful",
  1 "max_steps_reached", 11 "event_occurred", ...), in diffrax's own order, so a code means the same to diffrax
  and to a file; optimistix's ``RESULTS`` (root finds, fits), which diffrax's extends, share the table.
  A solve that ran out of steps is ``max_steps_reached`` with divergence "none": its own outcome, never a
  divergence (``OUTCOMES``).

The fits of ``mpajax.identify`` end in a ``FitOutcome`` the same way (``FitResult.outcome``, written by name
in its JSON: ``FIT_OUTCOMES``), and a refused fit's ``IdentificationError`` carries one too.

The codes are computed through the public comparison (``item == Enumeration.name``), never from an
enumeration's private value, and read by name: a stored code is compared with ``SUCCESSFUL``,
``NO_DIVERGENCE`` or ``NON_FINITE``, an item with its enumeration's member. ``tests/test_results.py`` checks
that every stored integer maps back to its name.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

__all__ = ["Divergence", "DIVERGENCE_CAUSES", "SOLVER_RESULTS", "NO_DIVERGENCE", "NON_FINITE", "SUCCESSFUL",
           "MAX_STEPS_RESULT", "OUTCOMES", "divergence_code", "result_code", "cause_name", "FitOutcome",
           "FIT_OUTCOMES", "fit_outcome_name"]


class Divergence(eqx.Enumeration):
    """Why a solve left the model's domain (the divergence event of ``simulate``), or ``none``."""

    none = "stayed in the model's domain"
    over_the_top = "over the top (|theta| > pi)"
    overstretched = "an MPA stretched to its braid length (L >= b, where Eq. 16 is singular)"
    non_finite = "a non-finite state"
    solver_failure = "the solver failed inside the model's domain"


class FitOutcome(eqx.Enumeration):
    """How a least-squares fit of ``mpajax.identify`` ended (``FitResult.outcome``), or why it was refused
    (``IdentificationError.outcome``)."""

    converged = "the fit converged"
    max_evaluations = ("the fit stopped at its limit of evaluations before converging: its values and errors are "
                       "those of its last point, not of a minimum")
    failed = "the least-squares solver failed"
    not_identifiable = ("the data do not identify the parameters (too few samples, a parameter never excited, or "
                        "collinear parameters)")


# A fit outcome's name, as JSON writes it: its index here.
FIT_OUTCOMES = ("converged", "max_evaluations", "failed", "not_identifiable")

# The stored code of each cause: its index here (the file contract above).
DIVERGENCE_CAUSES = ("none", "over_the_top", "overstretched", "non_finite", "solver_failure")

# diffrax's RESULTS names in diffrax's order (0.7): the stored ``result`` code of each is its index here.
SOLVER_RESULTS = ("successful", "max_steps_reached", "singular", "breakdown", "stagnation", "conlim",
                  "nonfinite_input", "nonlinear_max_steps_reached", "nonlinear_divergence", "nonfinite",
                  "dt_min_reached", "event_occurred", "max_steps_rejected", "internal_error")

# The stored codes that code reads by name: a cell or solve that stayed in the domain / succeeded.
NO_DIVERGENCE = DIVERGENCE_CAUSES.index("none")
NON_FINITE = DIVERGENCE_CAUSES.index("non_finite")
SUCCESSFUL = SOLVER_RESULTS.index("successful")
MAX_STEPS_RESULT = SOLVER_RESULTS.index("max_steps_reached")  # the stored code of a solve out of steps
# How a solve ended (``Solution.outcome``, simulate's summary): reached t_final, left the model's domain, or ran
# out of max_steps first.
OUTCOMES = ("completed", "diverged", "max_steps")


def _code(item, enum, names):
    """Index into ``names`` of ``item`` (any batch shape), -1 for a name not listed; public ``==`` only."""
    code = None
    for i, name in enumerate(names):
        hit = item == getattr(enum, name)
        code = jnp.where(hit, i, -1 if code is None else code).astype(jnp.int32)
    return code


def divergence_code(item: Divergence) -> jnp.ndarray:
    """The stored integer of a ``Divergence`` item (index into ``DIVERGENCE_CAUSES``)."""
    return _code(item, Divergence, DIVERGENCE_CAUSES)


def result_code(item) -> jnp.ndarray:
    """The stored integer of a diffrax ``RESULTS`` item (index into ``SOLVER_RESULTS``; -1 for a name a newer
    diffrax added and this tuple lacks). An optimistix ``RESULTS`` item (a root find, a least-squares fit) is
    promoted to diffrax's, which extends it, so both share one code table."""
    import diffrax as dfx  # here, not at import: the fixed-step map path loads no solver library
    import optimistix as optx

    if isinstance(item, optx.RESULTS):
        item = dfx.RESULTS.promote(item)
    return _code(item, dfx.RESULTS, SOLVER_RESULTS)


def cause_name(item) -> str:
    """The name of a concrete (not traced, scalar) ``Divergence`` item, e.g. "over_the_top"."""
    return DIVERGENCE_CAUSES[int(divergence_code(item))]


def fit_outcome_name(item: FitOutcome) -> str:
    """The name of a concrete ``FitOutcome`` item, e.g. "max_evaluations" (``FIT_OUTCOMES``)."""
    return FIT_OUTCOMES[int(_code(item, FitOutcome, FIT_OUTCOMES))]
