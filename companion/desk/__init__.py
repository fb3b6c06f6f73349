"""The desk tools: the ``paddypilot`` subcommands that run on a laptop, not on the boat
(evaluate, bench, replay, report, calibrate, synth, demo, sim), one module each."""
