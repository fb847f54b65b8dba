"""``python -m sim.dialect``: regenerate ``sim/dialect/outrider.py`` from ``outrider.xml``."""

from sim.dialect import generate

print(generate())
