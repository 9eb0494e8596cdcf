"""The experiment: fit the reference model to a photographed (or digitised) filament.

    image.py      photo -> centreline (scikit-image: background flattening, threshold, skeleton)
    fit.py        centreline -> alpha, stable piece, placement, scale; Young's modulus
    synthetic.py  synthetic photos and digitised centrelines rendered from the model

The image front end needs the optional ``fit`` extra (scikit-image, scipy); fit.py needs scipy.
"""

from drod.fit.fit import (
    Centreline,
    FitParams,
    FitResult,
    PieceFit,
    Placement,
    fit_centreline,
    read_centreline_csv,
    young_modulus,
)

__all__ = ["Centreline", "FitParams", "FitResult", "PieceFit", "Placement", "fit_centreline",
           "read_centreline_csv", "young_modulus"]
