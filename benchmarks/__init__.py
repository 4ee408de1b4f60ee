"""Performance measurements, run as `hjepa bench NAME --json` (commands, never timed tests).

Each module `benchmarks/NAME.py` exposes `add_arguments(parser)` and `run(args) -> dict`;
the CLI prints the dict as one JSON object on the last line."""
