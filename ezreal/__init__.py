"""The `ezreal` command line: operate, inspect and benchmark the EZREAL services."""
