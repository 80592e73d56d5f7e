"""Benchmarks (``make bench``): not part of ``make test``.

Each module ``benchmarks/bench_<topic>.py`` defines ``run(quick: bool) -> list[Row]``. A row states a
case, its measured figure, the baseline measured *in the same run* (or ``None``), their ratio and the
target it is held to. ``python -m benchmarks [--quick] [--only TOPIC] [--format json]`` prints them all.
"""
