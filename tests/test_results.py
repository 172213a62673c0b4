"""The stored integer codes of divergence causes and solver results map to the enumerations' names."""

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import mpajax
from mpajax._results import (
    DIVERGENCE_CAUSES,
    MAX_STEPS_RESULT,
    SOLVER_RESULTS,
    Divergence,
    divergence_code,
    result_code,
)


def test_every_stored_divergence_code_maps_to_its_name():
    assert len(DIVERGENCE_CAUSES) == len(Divergence) == len(set(DIVERGENCE_CAUSES))
    for i, name in enumerate(DIVERGENCE_CAUSES):
        assert int(divergence_code(getattr(Divergence, name))) == i


def test_every_diffrax_result_has_one_stored_code():
    """Every item of diffrax's RESULTS gets a distinct code, its index in SOLVER_RESULTS; an optimistix item
    (root find, fit) gets the code of the diffrax item of the same name."""
    assert len(SOLVER_RESULTS) == len(dfx.RESULTS) == len(set(SOLVER_RESULTS))
    for i, name in enumerate(SOLVER_RESULTS):
        assert int(result_code(getattr(dfx.RESULTS, name))) == i
        if hasattr(optx.RESULTS, name):
            assert int(result_code(getattr(optx.RESULTS, name))) == i
    assert SOLVER_RESULTS[0] == "successful"  # files read result == 0 as success
    from mpajax._modes import MAX_STEPS_RESULT as labelled  # the label rule's copy, which imports no solver

    assert SOLVER_RESULTS[MAX_STEPS_RESULT] == "max_steps_reached" and labelled == MAX_STEPS_RESULT


def test_codes_of_a_batch_under_jit():
    """A vmapped enumeration (a batch of cells) converts element-wise inside jit."""
    names = ["overstretched", "none", "non_finite"]
    codes = jnp.asarray([DIVERGENCE_CAUSES.index(n) for n in names])

    def item(c):  # a scalar code back to an item through Enumeration.where
        out = Divergence.none
        for i, n in enumerate(DIVERGENCE_CAUSES):
            out = Divergence.where(c == i, getattr(Divergence, n), out)
        return out

    batch = jax.vmap(item)(codes)
    np.testing.assert_array_equal(eqx.filter_jit(divergence_code)(batch), codes)


def test_a_diverging_solution_names_its_cause():
    """(2 pi, -0.056) at phi0 pi/2 swings over the top after ~4 s: the enumeration, its name and its code."""
    sol = mpajax.simulate(mpajax.Params().replace(omega=2 * np.pi, sigma=-0.056), t_final=6.0)
    assert bool(sol.divergence == Divergence.over_the_top) and bool(sol.diverged)
    assert sol.cause == "over_the_top" and "over the top" in Divergence[sol.divergence]
    assert bool(sol.result == dfx.RESULTS.event_occurred)
    assert int(result_code(sol.result)) == SOLVER_RESULTS.index("event_occurred")
