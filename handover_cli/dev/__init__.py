"""Aids for developing, demonstrating and documenting the toolkit, not used by any command: `synthetic` (seeded
feature stores with a learnable rule, for tests and benchmarks), `demo` (`make demo`: the real commands in order
on a generated clip) and `reference` (the docs' CLI and artifact reference pages, generated from the typer app and
the pydantic schemas by `docs/hooks.py`)."""
