"""Measuring gait, on model runs and recordings alike: observables (exact and smooth),
FE metrics, leg measures (bursts, stance coordination, freeze times, leg metrics), step
segmentation and gait summaries (:mod:`.steps`), and the model-versus-recording evaluation.

May import: :mod:`stickjax.model`, :mod:`stickjax.solve`, and from :mod:`stickjax.io` only
``recordings`` and ``errors``. Nothing above it (fit, mjx, app, ``io.schema``).
"""
