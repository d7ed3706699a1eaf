"""`ded bench`: the paper's tables I, II and III from one command (entries, runner, tables)."""

from ded.bench.entries import ENTRIES, ENTRY_NAMES, BenchSettings, Entry
from ded.bench.runner import BENCH_VERSION, run_bench
from ded.bench.tables import render_tables, write_section

__all__ = ["BENCH_VERSION", "ENTRIES", "ENTRY_NAMES", "BenchSettings", "Entry", "render_tables", "run_bench",
           "write_section"]
