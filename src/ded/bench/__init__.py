"""`ded bench`: the paper's tables I, II and III from one command (entries; plans: each job's runs and its key; runner; extras: the measures beyond the score; tables)."""

from ded.bench.entries import ENTRIES, ENTRY_NAMES, BenchSettings, Entry
from ded.bench.plans import BENCH_VERSION
from ded.bench.runner import run_bench
from ded.bench.tables import render_tables, write_section

__all__ = ["BENCH_VERSION", "ENTRIES", "ENTRY_NAMES", "BenchSettings", "Entry", "render_tables", "run_bench",
           "write_section"]
