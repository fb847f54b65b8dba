"""Pure planning algorithms of Outrider: grid, terrain, exposure belief, routing and sensing.

Nothing in this package reads a clock, opens a socket or speaks MAVLink; time arrives as an
argument and randomness as an explicit ``numpy.random.Generator``.
"""
