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
- :mod:`.report`: its JSON, Markdown and figure;
- :mod:`.pipeline`: what ``mpajax identify`` does with a log (the static fit of all of it or of its first part,
  the dynamic step scored on samples it did not fit, the report, the residual figure).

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
from .pipeline import DYNAMIC_SHARE as DYNAMIC_SHARE
from .pipeline import MIN_SCORED as MIN_SCORED
from .pipeline import identify_dynamic as identify_dynamic
from .pipeline import identify_static as identify_static
from .pipeline import plot_static_fit as plot_static_fit
from .pipeline import require_converged as require_converged
from .pipeline import sim_to_real_report as sim_to_real_report
from .pipeline import write_sim_to_real as write_sim_to_real
from .replay import replay_plant as replay_plant
from .report import plot_sim_to_real as plot_sim_to_real
from .report import report_markdown as report_markdown
from .report import to_json as to_json
from .scoring import check_split as check_split
from .scoring import sim_to_real as sim_to_real
from .static import FitResult as FitResult
from .static import fit_conservation as fit_conservation
from .static import fit_linear as fit_linear
from .static import fit_static as fit_static
from .static import identified_params as identified_params
from .static import identify_split as identify_split
