"""Benchmarks (docs/design.md §8): model latency and its regression guard, training-data
loading and stereo preprocessing throughput; each module writes its JSON and registers the
tables made of it (:data:`gp2.tables.TABLES`) beside the code that writes it, so each format has
one home, and every JSON starts with the one machine record of :mod:`gp2.bench.machine`.

The benchmarks sit above the core and the engine: nothing in the core imports ``gp2.bench``,
and ``gp2.bench`` imports no experiment. ``scripts/benchmark_*.py`` are their command lines.
Importing this package registers every benchmark table.
"""

from gp2.bench import guard, latency, leres_options, loader, preprocess

__all__ = ["guard", "latency", "leres_options", "loader", "preprocess"]
