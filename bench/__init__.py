"""bench: the side-by-side runner, benchmark presets, paper-format tables and micro-benchmarks; the CLI."""
