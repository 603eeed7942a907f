"""`python -m benchmarks.export [flags]`, started from any folder; --help lists the flags."""

from _launch import run_benchmark

if __name__ == "__main__":
    run_benchmark("export")
