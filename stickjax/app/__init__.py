"""The application layer: one ``run_*`` entry point per job (:mod:`.jobs`), the command line
(:mod:`.cli`, which only parses, stages the output folder and prints) and the figures
(:mod:`.plotting`, matplotlib imported lazily).

May import every other layer; nothing imports it.
"""
