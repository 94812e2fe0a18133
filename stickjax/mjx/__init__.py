"""The six-legged MuJoCo MJX body and replay: body geometry and MJCF (:mod:`.body`), the
batched replay, rendering, curve walking (T8) and the replay of recorded walks.

MuJoCo is imported lazily, on first use. May import: :mod:`stickjax.model`,
:mod:`stickjax.solve`, :mod:`stickjax.analysis`, ``io.recordings``/``io.errors``. Nothing of
fit, app or ``io.schema``.
"""
