"""Error bars on predicted cards (issue 14, docs/notes/uncertainty.md).

Every card a route produces carries a relative standard uncertainty of the headline
quantities (pressure to reach each level, out-of-die density, tensile strength, residual
radial stress) and an expected L1 (Eq 30), combining

* the replicate scatter of the composition itself (a measured card's own,
  :mod:`screening.data.scatter`; otherwise the calibration's default, flagged);
* the replicate scatter of the route's input cards, propagated linearly through the
  route (:mod:`~screening.uncertainty.propagate`: the route's weights, the lever of a
  demixing);
* the route's model error as a function of the route, its distance score and the level's
  pressure (:mod:`~screening.uncertainty.calibration`, the shipped ``calibration.json``):
  for mixings and dilutions fitted on fresh compositions pressed by the virtual press,
  for demixings by leave-one-out on the benchmark library.

Reading order: :mod:`~screening.uncertainty.propagate`,
:mod:`~screening.uncertainty.calibration`, :mod:`~screening.uncertainty.predict` (the
combination), :mod:`~screening.uncertainty.quantities` (a card's headline quantities by
the 0-D model, for calibrating), :mod:`~screening.uncertainty.loo` (the leave-one-out
records and the fit).

The route itself is the campaign's (:mod:`screening.campaign.routes`): functions here that
need one take it as an argument, so this package stays below the campaign, which uses it
for the error bars of its samples and for ``suggest`` (:mod:`screening.campaign.errorbars`,
:mod:`screening.campaign.suggest`).
"""

from screening.data.scatter import QUANTITIES, Scatter, scatter_of
from screening.uncertainty.calibration import Calibration, load_calibration
from screening.uncertainty.predict import Prediction, predict

__all__ = ["QUANTITIES", "Calibration", "Prediction", "Scatter", "load_calibration",
           "predict", "scatter_of"]
