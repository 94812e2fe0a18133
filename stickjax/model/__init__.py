"""The model: pure vector fields over named state pytrees, parameters as array leaves.

Lives here: smooth numerics (:mod:`.numerics`), command schedules (:mod:`.schedules`),
neurons, synapses, muscles, the FTi joint (:mod:`.joints`), the isolated flexor–extensor
system (:mod:`.fe`) and the three-joint leg's vector field (:mod:`.leg`).

May import: jax, equinox, numpy — and nothing else of stickjax. Every other layer builds on it.
"""
