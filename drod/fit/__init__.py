"""The experiment: fit the reference model to a photographed (or digitised) filament.

    image.py        photo -> centreline (scikit-image: background flattening, threshold, skeleton)
    fit.py          centreline -> alpha, stable piece, placement, scale; Young's modulus
    problem.py      the fit's least-squares problem (model curves of a piece, residuals (R))
    uncertainty.py  the profile interval, the block jackknife, the per-piece misfit profiles
    band.py         turns lying against one another: the model's tube fitted to the photo's band
    photofit.py     a photo's fit from its extraction (the driver of drod fit and drod fit-series)
    photo.py        reading a photo (EXIF, 8/16 bit, grey/RGB/RGBA) and its reduced scales
    synthetic.py    synthetic photos and digitised centrelines rendered from the model

The image front end needs the optional ``fit`` extra (scikit-image, scipy); fit.py needs scipy.

Statuses (``FitResult.status``, ``FitError.status``): the one list is
:data:`drod.fit.fit.FIT_STATUSES` (status -> (success, meaning)). Successes ("fitted",
"interval_flagged") are returned; failures are raised as :class:`FitRefused` (a ValueError:
"bad_input", "unordered", "no_equilibrium", "at_bound") or :class:`FitFailed` (a RuntimeError:
"not_converged", "reference_failed").
"""

from drod.fit.fit import (
    FIT_STATUSES,
    Centreline,
    FitError,
    FitFailed,
    FitParams,
    FitRefused,
    FitResult,
    NeighbourCheck,
    NeighbourFit,
    PieceFit,
    Placement,
    fit_centreline,
    neighbour_n,
    read_centreline_csv,
    young_modulus,
)

__all__ = ["Centreline", "FitParams", "FitResult", "PieceFit", "Placement", "fit_centreline",
           "read_centreline_csv", "young_modulus", "FIT_STATUSES", "FitError", "FitRefused", "FitFailed",
           "NeighbourCheck", "NeighbourFit", "neighbour_n"]
