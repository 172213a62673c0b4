"""Identification of the MPA model from rig logs, and the sim-to-real report (docs/identify.md).

Layers, each importing only those above it in this list:

- :mod:`.logdata`: a log's columns and metadata, the set-points in force, vents, the regulator lag, the
  split, theta' from the angle; the errors ``IdentificationError`` and ``Sim2RealError``;
- :mod:`.replay`: the open-loop plant replayed against a log;
- :mod:`.static`: the static least-squares fits of Eq. 18 and Eq. 14 (Levenberg-Marquardt);
- :mod:`.dynamic`: the multiple-shooting fit of gamma, the regulator lag, the delay and the angle offset,
  and the open-loop errors of a parameter set;
- :mod:`.scoring`: the held-out sim-to-real errors before and after identification; the in-process
  virtual-rig log;
- :mod:`.report`: its JSON, Markdown and figure.

Every fit returns a :class:`FitResult` whose ``outcome`` is a :class:`FitOutcome` (``converged``, or
``max_evaluations``: stopped at its limit); a refused fit raises :class:`IdentificationError` with its
``outcome`` (``not_identifiable``, ``failed``).
"""

from .._results import FIT_OUTCOMES as FIT_OUTCOMES
from .._results import FitOutcome as FitOutcome
from .._results import fit_outcome_name as fit_outcome_name
from .dynamic import dynamic_params as dynamic_params
from .dynamic import fit_dynamic as fit_dynamic
from .dynamic import fit_static_dynamic as fit_static_dynamic
from .dynamic import prediction_error as prediction_error
from .dynamic import replay_error as replay_error
from .logdata import IdentificationError as IdentificationError
from .logdata import Sim2RealError as Sim2RealError
from .logdata import delayed as delayed
from .logdata import estimate_lag as estimate_lag
from .logdata import samples_from_log as samples_from_log
from .logdata import setpoints as setpoints
from .logdata import split_index as split_index
from .logdata import vented as vented
from .logdata import with_log_controller as with_log_controller
from .replay import replay_plant as replay_plant
from .report import plot_sim_to_real as plot_sim_to_real
from .report import report_markdown as report_markdown
from .report import to_json as to_json
from .scoring import check_split as check_split
from .scoring import sim_to_real as sim_to_real
from .scoring import virtual_log as virtual_log
from .static import FitResult as FitResult
from .static import fit_conservation as fit_conservation
from .static import fit_linear as fit_linear
from .static import fit_static as fit_static
from .static import identified_params as identified_params
from .static import identify_split as identify_split
