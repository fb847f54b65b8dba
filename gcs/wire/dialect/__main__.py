"""``python -m gcs.wire.dialect``: regenerate ``gcs/wire/dialect/outrider.py`` from
``outrider.xml``."""

from gcs.wire.dialect import generate

print(generate())
