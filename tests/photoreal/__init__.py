"""An independent photo renderer for the hard benchmark of ``drod fit`` (issue 18, item 6).

Written without reading ``drod.fit`` or ``tools/synth_photo.py`` and importing nothing from drod,
so its photos do not share the fit's conventions:

- :mod:`photoreal.shape`: the filament's true centreline, the seed's six-variable BVP (section III)
  solved with ``scipy.integrate.solve_bvp`` and followed from the rest shape through its folds by a
  pseudo-arclength continuation in the (u2(0), alpha) plane; stability from a finite-element
  eigenvalue of -d2/ds2 - alpha (1 - s) sin theta.
- :mod:`photoreal.scene`: a shaded 3D tube with its cast shadow, the clamp block, backgrounds,
  clutter, camera pitch (homography), blur, noise, JPEG and the format variants.
- :mod:`photoreal.cases`: the development and benchmark sets (deterministic from seeds).

Only numpy, scipy (integrate, linalg for the shape; ndimage for the images) and Pillow.
"""
