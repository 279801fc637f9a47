"""Benchmarks (``assistd bench ...``), one module per bench, all on the simulator.

``monitor``       the event monitor against Farneback; the simulator's render rate
``segment``       parsing speed and accuracy on the seeded scene set (``parse_scenes``)
``symbols``       the symbol reader on blocks printed in held-out faces
``execution``     the robot phase's success rate in the simulator
``pipeline``      the closed loop timed, and the soak (memory, loop lag)

Benchmarks sit on top: they may import any layer below; nothing below imports them.
"""
