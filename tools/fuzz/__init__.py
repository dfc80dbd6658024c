"""Fuzzing tools for the edge parsers."""
