"""Benchmarks (importable; nothing runs at import)."""
