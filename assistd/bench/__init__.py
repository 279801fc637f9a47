"""Benchmarks (``assistd bench ...``), one module per bench, all on the simulator.

``monitor``       the event monitor against Farneback; the simulator's render rate
``segment``       parsing speed and accuracy on the seeded scene set (``parse_scenes``)
``symbols``       the symbol reader on blocks printed in held-out faces
``execution``     the robot phase's success rate in the simulator
``pipeline``      the closed loop timed: overhead to the arm, loop lag, payload, planner calls
``soak``          a long run on accelerated simulated time: memory, loop lag, drops
``sim_loop``      what those two share: the loop's config, the run, the common figures
``loop_probes``   the clock-reading wrappers they put around the running daemon

Benchmarks sit on top: they may import any layer below; nothing below imports them.
"""
