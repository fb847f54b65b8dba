"""Performance benchmarks, each comparing against a reference measured in the same run.

Run with ``outrider bench NAME [--json]``. Benchmarks print figures; tests never assert times.
"""
